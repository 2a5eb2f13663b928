"""The ``Environment`` interface on a Spot: the agent's actions become skills, the cameras observations.

A robot holds no hidden world and no names of its own: the agent names what its detector
finds (``cup1``, ``box1``) and declares each name with the position it holds for it
(``SpotEnv.resolve``); the skills act on those positions (vision frame), and the robot's
self-knowledge (hand empty, holding, reachable, in view, drawer open) is kept over the
agent's names by the domain's own effects on those predicates, after each skill that
succeeded. A site's fixed objects (``Site.objects``) lend their surveyed pose to the
agent's object of the same name, or of the same type nearest to it.

A failed skill is an illegal step whose reason says what happened (``grasp cup1: grasp
failed (MANIP_STATE_GRASP_FAILED)``, ``walk ...: E-Stop triggered``, ``...: timed out after
30 s (the robot was told to stop)``); after an E-Stop, a lost lease or a dropped
connection every further step is refused with the same reason.

A look at a position (``(lookatposition robot NAME)``, which the agent chooses for an object
it is not yet sure exists) turns the cameras to the position the agent declared for NAME:
the first look turns the body where it stands and gazes the hand camera at it (gripper
free), the next steps back to the body-view distance; the domain's facts are unchanged, and
a later look at a fact first puts the cameras back where the last move had them. ``close()`` (and leaving
``with``) ends the connection safely whatever happened.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from bklva.envs.spot.config import Site, SpotError
from bklva.envs.spot.connection import SkillFailure, SpotConnection, _rpc_reason, _sdk
from bklva.envs.spot.connection import walk_done
from bklva.envs.spot.observe import capture
from bklva.envs.spot.skills import SKILLS
from bklva.errors import BklvaError
from bklva.observation import Observation, Referent, StepInfo
from bklva.pddl.model import And, Atom, ForallEffect, Literal, Not, When
from bklva.tasks import robot_domain, task_spec
from bklva.tasks.predicates import LOOK_SCHEMAS, POSITION_LOOK, kind_of
from bklva.tasks.world import ROBOT

FIXED_MATCH = 0.6  # metres within which a detected object of a site object's type is that object
# The skills that leave the cameras on an object for the looks that follow (the domain's
# "in view" facts): after a look at a position turned them away, a look at a fact puts them back.
VIEW_SKILLS = frozenset({"movetoreachobject", "movetobodyviewobject", "movetohandviewobject",
                         "movetohandviewobjectfromtop", "observedrawercontent", "weighobject"})
# The looks that take their frames where the cameras are (the domain's observations).
SENSING = (LOOK_SCHEMAS - {POSITION_LOOK}) | {"observecupcontent"}


class SpotEnv:
    """``reset()`` connects (if not yet connected), stands and looks; ``step(action)`` runs a skill."""

    def __init__(self, task: str, connection: SpotConnection, site: Site | None = None):
        self.task = task
        self.spec = task_spec(task)
        self.conn = connection
        self.site = site or Site()
        self.domain = robot_domain()
        self.shots: dict = {}
        self.failures: list[str] = []  # every skill failure's reason, in order
        self._facts: set[Atom] = set()
        self._referents: dict[str, Referent] = {}
        self.position_looks: dict[str, int] = {}  # looks at each name's position so far (the viewpoint alternates)
        self._view_move: tuple[str, tuple] | None = None  # the skill that put the cameras where they are
        self._looked_away = False  # a look at a position turned them away since
        self._broken: str | None = None
        self._available: set[str] = set()
        self._site_pose = np.eye(4)  # the site's frame in the vision frame (set at reset)
        self.describe = f"spot:{connection.hostname}" + (" (dry run)" if connection.dry_run else "")

    # -- interface -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> Observation:
        """Connect and stand (once), walk to the site's start place, and look; ``seed`` is for the interface."""
        if self.conn.robot is None:
            self.conn.open()
        try:
            sources = self.conn.image_client.list_image_sources(timeout=self.conn.rpc_timeout)
        except _sdk().Error as exc:
            raise SpotError(f"cannot list the robot's cameras: {_rpc_reason(exc)}") from None
        self._available = {s.name for s in sources}
        if not any(c.color in self._available for c in self.site.cameras):
            raise SpotError("none of the configured cameras is on this robot; it offers: "
                            + ", ".join(sorted(self._available)), path=self.site.path)
        self._broken = None
        self._referents = {}
        self.position_looks = {}
        self._view_move, self._looked_away = None, False
        self.failures = []
        try:
            state = self.conn.state()
        except _sdk().Error as exc:
            raise SpotError(f"cannot read the robot's state: {_rpc_reason(exc)}") from None
        if state.manipulator_state.is_gripper_holding_item:
            raise SpotError("the gripper holds something: empty it before the run")
        self._facts = {Atom("handempty", (ROBOT,))}
        try:
            self._site_pose = self._start_pose() if self.site.frame == "start" else np.eye(4)
        except SkillFailure as exc:
            raise SpotError(f"no body pose at the start: {exc.reason}") from None
        if self.site.start is not None:
            from bosdyn.client.frame_helpers import VISION_FRAME_NAME
            from bosdyn.client.robot_command import RobotCommandBuilder

            x, y, yaw = self.place(self.site.start)
            try:
                self.conn.command(f"walk to the start place {self.site.start}",
                                  RobotCommandBuilder.synchro_se2_trajectory_point_command(x, y, yaw, VISION_FRAME_NAME),
                                  walk_done, self.limit("walk"), end_time=True)
            except SkillFailure as exc:
                raise SpotError(f"the robot did not reach its start place: {exc.reason}") from None
        try:
            return self._observe(None)
        except SkillFailure as exc:
            raise SpotError(f"no first look: {exc.reason}") from None

    def step(self, action: str) -> tuple[Observation, StepInfo]:
        if self.conn.robot is None:
            raise BklvaError("step() before reset()")
        if self._broken is not None:
            return self._blind(None), StepInfo(False, f"{action}: {self._broken}")
        parts = action.strip().strip("()").split()
        if not parts or parts[0] not in {a.name for a in self.domain.actions}:
            return self._blind(None), StepInfo(False, f"{action}: no such action in the robot domain")
        schema = self.domain.action(parts[0])
        args = parts[1:]
        if len(args) != len(schema.params):
            return self._blind(None), StepInfo(False, f"{action}: wrong arguments for {schema.name}")
        for a, (_, t) in zip(args, schema.params):
            typ = "robot" if a == ROBOT else (self._referents[a].type if a in self._referents else None)
            if typ is None:
                return self._blind(None), StepInfo(False, f"{action}: {a} is not an object the agent has declared")
            if not self.domain.is_subtype(typ, t):
                return self._blind(None), StepInfo(False, f"{action}: {a} is a {typ}, not a {t}")
        binding = {v: a for (v, _), a in zip(schema.params, args)}
        why = self._robot_precondition(schema.precondition, binding)
        if why is not None:
            return self._blind(None), StepInfo(False, f"{action}: its precondition does not hold: {why}")
        observed = None if schema.observe is None else schema.observe.substitute(binding)
        try:
            self._view_back(schema.name)
            if schema.name not in LOOK_SCHEMAS or schema.name == POSITION_LOOK:
                SKILLS[schema.name](self, *args)
                self._apply(schema.effects, binding)
            self._note_view(schema.name, args)
            return self._observe(observed), StepInfo(True)
        except SkillFailure as exc:
            self.failures.append(exc.reason)
            if exc.fatal:
                self._broken = exc.reason
            self.conn.note(f"{action} failed: {exc.reason}")
            return self._blind(None), StepInfo(False, f"{action}: {exc.reason}")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> SpotEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def goal_reached(self) -> bool:
        raise BklvaError("a robot has no hidden world to check its goal against")

    # -- the agent's names -----------------------------------------------------------------

    def resolve(self, referents) -> frozenset[Atom]:
        """Keep the agent's names and positions; the robot's self-knowledge over them. (A robot has no
        oracle channel: there is no truth to give.)"""
        self._referents = {n: r if isinstance(r, Referent) else Referent(*r) for n, r in referents.items()}
        known = set(self._referents) | {ROBOT}
        return frozenset(a for a in self._facts if set(a.args) <= known)

    @property
    def referents(self) -> dict[str, Referent]:
        return dict(self._referents)

    # -- what skills ask -------------------------------------------------------------------

    def limit(self, kind: str) -> float:
        return float(self.conn.limits.get(kind, 10.0))

    def fixed_object(self, name: str):
        """The site's fixed object the agent's ``name`` is: by name, else the nearest of its type."""
        if name in self.site.objects:
            return self.site.objects[name]
        ref = self._referents.get(name)
        if ref is None or ref.position is None:
            return None
        best = None
        for o in self.site.objects.values():
            if not self.domain.is_subtype(o.type, ref.type) and not self.domain.is_subtype(ref.type, o.type):
                continue
            d = math.dist(self.site_point(o.centre), ref.position)
            if d <= FIXED_MATCH + max(o.size[:2]) / 2 and (best is None or d < best[0]):
                best = (d, o)
        return None if best is None else best[1]

    def _start_pose(self) -> np.ndarray:
        """The site frame in the vision frame: the body now, on the ground, turned by its yaw alone."""
        x, y, _ = self.body_position()
        yaw = self.body_yaw()
        m = np.eye(4)
        m[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        m[:3, 3] = (x, y, 0.0)
        return m

    def site_point(self, p) -> tuple[float, float, float]:
        """A site-frame point in the vision frame."""
        return tuple(float(v) for v in (self._site_pose @ np.array([*p, 1.0]))[:3])

    def place(self, name: str) -> tuple[float, float, float]:
        """A named place of the site as (x, y, yaw) in the vision frame."""
        p = self.site.places[name]
        x, y, _ = self.site_point((p.x, p.y, 0.0))
        return x, y, p.yaw + math.atan2(self._site_pose[1, 0], self._site_pose[0, 0])

    def position_of(self, name: str) -> tuple[float, float, float]:
        fixed = self.fixed_object(name)
        if fixed is not None:
            return self.site_point(fixed.centre)
        ref = self._referents.get(name)
        if ref is None or ref.position is None:
            raise SkillFailure(f"{name}: the agent holds no position for it")
        return tuple(float(v) for v in ref.position)

    def top_of(self, name: str) -> tuple[float, float, float]:
        fixed = self.fixed_object(name)
        if fixed is not None:
            x, y, z = fixed.position
            return self.site_point((x, y, z + fixed.size[2]))
        return self.position_of(name)

    def _body(self):
        from bosdyn.client.frame_helpers import BODY_FRAME_NAME, VISION_FRAME_NAME, get_a_tform_b

        try:
            snap = self.conn.state().kinematic_state.transforms_snapshot
        except _sdk().Error as exc:
            raise SkillFailure(f"reading the robot state: connection to the robot lost ({_rpc_reason(exc)})",
                               fatal=True) from None
        t = get_a_tform_b(snap, VISION_FRAME_NAME, BODY_FRAME_NAME)
        if t is None:
            raise SkillFailure("the robot state has no body pose in the vision frame", fatal=True)
        return t

    def body_position(self) -> tuple[float, float, float]:
        t = self._body()
        return (t.x, t.y, t.z)

    def body_yaw(self) -> float:
        m = self._body().to_matrix()
        return math.atan2(m[1, 0], m[0, 0])

    def holding(self) -> str | None:
        return next((a.args[1] for a in self._facts if a.pred == "holding"), None)

    def gripper_holds(self) -> bool:
        try:
            return bool(self.conn.state().manipulator_state.is_gripper_holding_item)
        except _sdk().Error as exc:
            raise SkillFailure(f"reading the gripper: connection to the robot lost ({_rpc_reason(exc)})",
                               fatal=True) from None

    # -- internals -------------------------------------------------------------------------

    def _robot_precondition(self, f, binding) -> str | None:
        """The first literal over the robot's own predicates that the robot knows does not hold."""
        if isinstance(f, And):
            for g in f.args:
                why = self._robot_precondition(g, binding)
                if why is not None:
                    return why
            return None
        positive = True
        if isinstance(f, Not):
            f, positive = f.arg, False
        if isinstance(f, Atom) and kind_of(f.pred) == "robot":
            atom = f.substitute(binding)
            if (atom in self._facts) != positive:
                return f"{atom} is {'false' if positive else 'true'}"
        return None

    def _objects_of(self, typ: str) -> list[str]:
        names = [n for n, r in self._referents.items() if self.domain.is_subtype(r.type, typ)]
        return names + ([ROBOT] if self.domain.is_subtype("robot", typ) else [])

    def _holds(self, f, binding) -> bool:
        if isinstance(f, And):
            return all(self._holds(g, binding) for g in f.args)
        if isinstance(f, Not):
            return not self._holds(f.arg, binding)
        if isinstance(f, Atom):
            return f.substitute(binding) in self._facts
        return False

    def _apply(self, effects, binding) -> None:
        """The action's effects on the robot's own predicates (the rest the cameras tell)."""
        adds, dels = set(), set()

        def walk(items, b):
            for e in items:
                if isinstance(e, Literal):
                    if kind_of(e.atom.pred) == "robot":
                        (adds if e.positive else dels).add(e.atom.substitute(b))
                elif isinstance(e, When):
                    if self._holds(e.condition, b):
                        walk(e.effects, b)
                elif isinstance(e, ForallEffect):
                    pools = [self._objects_of(t) for _, t in e.params]
                    for combo in itertools.product(*pools):
                        walk(e.effects, {**b, **{v: c for (v, _), c in zip(e.params, combo)}})

        walk(effects, binding)
        self._facts = (self._facts - dels) | adds

    def _note_view(self, name: str, args) -> None:
        """Which skill put the cameras where they are (None: a skill that leaves them anywhere)."""
        if name == POSITION_LOOK:
            self._looked_away = True
        elif name in VIEW_SKILLS:
            self._view_move, self._looked_away = (name, tuple(args)), False
        elif name not in SENSING:
            self._view_move, self._looked_away = None, False

    def _view_back(self, name: str) -> None:
        """Before a look at a fact: where a look at a position turned the cameras away from the
        view the domain says they have, the skill that gave that view runs again."""
        if name in SENSING and self._looked_away and self._view_move is not None:
            move, args = self._view_move
            self.conn.note(f"the cameras back to ({move} {' '.join(args)}) after a look at a position")
            SKILLS[move](self, *args)
            self._looked_away = False

    def _capture(self):
        try:
            frames, shots = capture(self.conn.image_client, self.site.cameras, self._available,
                                    timeout=self.conn.rpc_timeout)
        except _sdk().Error as exc:
            raise SkillFailure(f"capturing images: connection to the robot lost ({_rpc_reason(exc)})",
                               fatal=True) from None
        self.shots = shots
        return frames

    def capture_now(self) -> None:
        """Take the images afresh (a skill choosing a pixel needs the view it has now)."""
        if not self.conn.dry_run:
            self._capture()

    def _observe(self, sensed: Atom | None) -> Observation:
        frames = self._capture()
        return self._observation(frames, sensed)

    def _blind(self, sensed: Atom | None) -> Observation:
        """After a failure: a fresh look where the robot still answers, else no images."""
        frames: tuple = ()
        if self._broken is None:
            try:
                frames = self._capture()
            except SkillFailure as exc:
                self._broken = exc.reason
        return self._observation(frames, sensed)

    def _observation(self, frames, sensed) -> Observation:
        known = set(self._referents) | {ROBOT}
        facts = frozenset(a for a in self._facts if set(a.args) <= known)
        return Observation(tuple(frames), facts, sensed, shows_contents=self.spec.fully_observable)

