"""The skills behind the robot domain's operators, as Spot commands.

Every skill takes the agent's names and the positions the agent holds for them (vision
frame), turns them into SDK commands (a body trajectory, an arm pose or gaze, a grasp at a
pixel through the manipulation API, the gripper), and polls each command's feedback within
the site's time limit for its kind. A skill returns nothing on success and raises
``SkillFailure`` with the reason otherwise; the environment reports that reason as the
simulated environment reports an illegal step.
"""

from __future__ import annotations

import math

import numpy as np

from bklva.envs.spot.connection import (
    SkillFailure,
    arm_pose_done,
    carry_done,
    gaze_done,
    grasp_done,
    gripper_done,
    walk_done,
)
from bklva.envs.spot.observe import project
from bklva.tasks.predicates import POSITION_LOOK

HAND_ABOVE = 0.45  # metres above an object's top for a top-down hand view
PLACE_ABOVE = 0.2  # metres above a surface or a container's rim to open the gripper
DRAWER_PULL = 0.3  # metres a drawer is pulled out or pushed in


def _builder():
    from bosdyn.client.robot_command import RobotCommandBuilder

    return RobotCommandBuilder


def _vision() -> str:
    from bosdyn.client.frame_helpers import VISION_FRAME_NAME

    return VISION_FRAME_NAME


def walk_to(env, name: str, standoff: float | None = None) -> None:
    """Walk until the body stands ``standoff`` metres from the object, facing it."""
    walk_facing(env, env.position_of(name), name, env.site.standoff if standoff is None else standoff)


def walk_facing(env, target, what: str, standoff: float | None) -> None:
    """Walk until the body stands ``standoff`` metres from ``target`` (vision frame), facing it;
    ``standoff=None``: turn where the body stands, walking nowhere."""
    body = env.body_position()
    d = np.array(target[:2]) - np.array(body[:2])
    dist = float(np.linalg.norm(d))
    heading = math.atan2(d[1], d[0]) if dist > 1e-6 else env.body_yaw()
    if standoff is None or abs(dist - standoff) < 0.1:
        goal = np.array(body[:2])  # already there: only turn to face it
    else:
        goal = np.array(target[:2]) - standoff * np.array([math.cos(heading), math.sin(heading)])
    cmd = _builder().synchro_se2_trajectory_point_command(float(goal[0]), float(goal[1]), float(heading), _vision())
    env.conn.command(f"walk to ({goal[0]:.2f}, {goal[1]:.2f}, yaw {heading:.2f}) in vision, facing {what}",
                     cmd, walk_done, env.limit("walk"), end_time=True)


def arm_rest(env) -> None:
    """Stow the arm when the hand is empty, carry what it holds otherwise."""
    B = _builder()
    if env.holding() is None:
        env.conn.command("stow the arm", B.arm_stow_command(), carry_done, env.limit("arm"))
    else:
        env.conn.command("carry position", B.arm_carry_command(), carry_done, env.limit("arm"))


def gaze_at(env, name: str) -> None:
    x, y, z = env.position_of(name)
    env.conn.command(f"gaze the hand camera at {name} ({x:.2f}, {y:.2f}, {z:.2f})",
                     _builder().arm_gaze_command(x, y, z, _vision()), gaze_done, env.limit("arm"))


def hand_above(env, name: str, height: float, what: str) -> None:
    """The hand straight above the object's top, looking down (the gripper's x axis along -z)."""
    x, y, z = env.top_of(name)
    s = math.sqrt(0.5)
    env.conn.command(f"{what}: hand to ({x:.2f}, {y:.2f}, {z + height:.2f}) above {name}, pointing down",
                     _builder().arm_pose_command(x, y, z + height, s, 0.0, s, 0.0, _vision(), seconds=2),
                     arm_pose_done, env.limit("arm"))


def gripper(env, fraction: float, what: str) -> None:
    env.conn.command(what, _builder().claw_gripper_open_fraction_command(fraction), gripper_done, env.limit("gripper"))


def grasp(env, name: str) -> None:
    """Grasp the object at the pixel where its position appears in the latest hand (else body) image."""
    from bosdyn.api import geometry_pb2, manipulation_api_pb2

    target = env.position_of(name)
    for shot in sorted(env.shots.values(), key=lambda s: s.frame.name != "hand"):
        px = project(shot.frame, target)
        if px is None or shot.pinhole is None:
            continue
        pick = manipulation_api_pb2.PickObjectInImage(
            pixel_xy=geometry_pb2.Vec2(x=px[0], y=px[1]), transforms_snapshot_for_camera=shot.transforms_snapshot,
            frame_name_image_sensor=shot.frame_name_image_sensor, camera_model=shot.pinhole)
        req = manipulation_api_pb2.ManipulationApiRequest(pick_object_in_image=pick)
        env.conn.manipulation(f"grasp {name} at pixel ({px[0]:.0f}, {px[1]:.0f}) of {shot.source}", req, grasp_done,
                              env.limit("grasp"))
        if not env.conn.dry_run and not env.gripper_holds():
            raise SkillFailure(f"grasp {name}: the grasp ended but the gripper holds nothing")
        return
    if env.conn.dry_run:
        # Nothing moved, so the cameras may not see it from here; a real run would have walked up.
        env.conn.note(f"dry run, not sent: grasp {name} (no image from where the robot stands shows it)")
        return
    raise SkillFailure(f"grasp {name}: its position is in no camera image (look at it first)")


# -- one function per operator of the domain (args: the agent's names, the robot first) -----------

def move_to_reach(env, r, o):
    walk_to(env, o)
    arm_rest(env)


def move_to_body_view(env, r, m):
    walk_to(env, m, env.site.standoff + 0.4)
    arm_rest(env)


def move_to_hand_view(env, r, m):
    walk_to(env, m)
    gaze_at(env, m)


def move_to_hand_view_from_top(env, r, m):
    walk_to(env, m)
    hand_above(env, m, HAND_ABOVE, "look from above")


def pick(env, r, m, s):
    # The domain keeps "in hand view" after other moves; the body may have walked on since:
    # walk back, gaze at the object and take the hand image the grasp pixel is chosen in.
    walk_to(env, m)
    gaze_at(env, m)
    env.capture_now()
    gripper(env, 1.0, "open the gripper")
    grasp(env, m)
    env.conn.command("carry position", _builder().arm_carry_command(), carry_done, env.limit("arm"))


def place(env, r, m, s, *, inside: bool):
    walk_to(env, s)
    hand_above(env, s, PLACE_ABOVE, "place " + ("inside" if inside else "on top"))
    gripper(env, 1.0, f"release {m}")
    if not env.conn.dry_run and env.gripper_holds():
        raise SkillFailure(f"release {m}: the gripper still holds it")
    env.conn.command("stow the arm", _builder().arm_stow_command(), carry_done, env.limit("arm"))


def drawer(env, r, d, *, open_it: bool):
    """Grasp the drawer's handle (its front, towards the robot), pull or push it, let go, stow."""
    walk_to(env, d)
    gaze_at(env, d)
    env.capture_now()
    gripper(env, 1.0, "open the gripper")
    grasp(env, d)
    x, y, z = env.position_of(d)
    body = env.body_position()
    away = np.array(body[:2]) - np.array([x, y])
    away = away / (np.linalg.norm(away) or 1.0)
    step = DRAWER_PULL if open_it else -DRAWER_PULL
    gx, gy = x + step * away[0], y + step * away[1]
    yaw = math.atan2(-away[1], -away[0])  # the gripper keeps pointing at the drawer, level
    env.conn.command(f"{'pull' if open_it else 'push'} {d} to ({gx:.2f}, {gy:.2f}, {z:.2f})",
                     _builder().arm_pose_command(gx, gy, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2), _vision(),
                                                 seconds=2),
                     arm_pose_done, env.limit("arm"))
    gripper(env, 1.0, f"let go of {d}")
    env.conn.command("stow the arm", _builder().arm_stow_command(), carry_done, env.limit("arm"))


def look(env, r, *objects):
    """Sensing: the cameras are already where the preceding move put them; the frames are taken afresh."""


def look_at_position(env, r, o):
    """The cameras on the position the agent declared for ``o`` (a tentative object, perhaps a
    phantom: the position is a place like any other, so the site's surveyed poses are not used).

    Two viewpoints, taken in turn, so that a second look brings a view the first did not: the
    body turns where it stands to face the position and, with the gripper free, the hand
    camera gazes at it; the next look steps back to the body-view distance, arm at rest, so
    the body cameras see it from farther off (the simulator's looks alternate the same way)."""
    ref = env.referents.get(o)
    if ref is None or ref.position is None:
        raise SkillFailure(f"look at {o}: the agent holds no position for it")
    point = tuple(float(v) for v in ref.position)
    n = env.position_looks[o] = env.position_looks.get(o, 0) + 1
    where = f"{o}'s position ({point[0]:.2f}, {point[1]:.2f}, {point[2]:.2f})"
    if n % 2:
        walk_facing(env, point, where, None)
        if env.holding() is None:
            x, y, z = point
            env.conn.command(f"gaze the hand camera at {where}", _builder().arm_gaze_command(x, y, z, _vision()),
                             gaze_done, env.limit("arm"))
    else:
        walk_facing(env, point, where, env.site.standoff + 0.4)
        arm_rest(env)


def look_into_drawer(env, r, d):
    hand_above(env, d, HAND_ABOVE, "look into the drawer")


def weigh(env, r, b, s):
    """The hand camera looks at the scale: what the box weighs is read off its display by the perceiver."""
    walk_to(env, s)
    gaze_at(env, s)


SKILLS = {
    "movetoreachobject": move_to_reach,
    "movetobodyviewobject": move_to_body_view,
    "movetohandviewobject": move_to_hand_view,
    "movetohandviewobjectfromtop": move_to_hand_view_from_top,
    "pickobjectfromtop": pick,
    "pickobjectfromcontainer": pick,
    "placeobjectontop": lambda env, r, m, s: place(env, r, m, s, inside=False),
    "placeobjectinside": lambda env, r, m, c: place(env, r, m, c, inside=True),
    "opendrawer": lambda env, r, d: drawer(env, r, d, open_it=True),
    "closedrawer": lambda env, r, d: drawer(env, r, d, open_it=False),
    "observecupcontent": look,
    "observedrawercontent": look_into_drawer,
    "weighobject": weigh,
    POSITION_LOOK: look_at_position,
}
