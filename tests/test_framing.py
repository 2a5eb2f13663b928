"""Large generated scenes get a camera resolution at which their start views show every object."""

import pytest

from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.envs.visibility import framing_resolution, start_framing, visible_bodies
from bklva.tasks.scene import Viewpoint
from bklva.tasks import make_world
from bklva.tasks.world import scene_state


def _start(task, sizes):
    world = make_world(task, 0, sizes)
    return scene_state(world, frozenset(world.atoms), world.start_view), world.start_view


def test_a_small_scene_keeps_the_default_resolution():
    assert framing_resolution(*_start("empty-cup-removal", {"cups": 4, "tables": 2})) == (320, 240)


def test_sixty_four_cups_are_seen_only_at_a_larger_resolution():
    state, view = _start("empty-cup-removal", {"cups": 64, "tables": 2})
    cups = {b.name for b in state.bodies if b.kind == "cup"}
    small = set().union(*visible_bodies(state, view).values())
    assert not cups & small  # at 320 x 240 the agent would see none of them
    width, height = framing_resolution(state, view)
    assert width > 320
    assert cups <= set().union(*visible_bodies(state, view, width=width, height=height).values())


# -- the start framing: every object the task starts with is in the start views ---------------


SIZES = [("cup-pick-place", {"cups": c}) for c in range(1, 9)] + [
    ("empty-cup-removal", {"cups": 8, "tables": 2}), ("drawer-cleaning", {"drawers": 16, "objects": 2}),
    ("sort-weight", {})]


def _shown(world, view, size):
    state = scene_state(world, frozenset(world.atoms), view)
    views = visible_bodies(state, view, width=size[0], height=size[1])
    return {b.name for b in state.bodies if b.visible and b.name != state.held}, set().union(*views.values())


@pytest.mark.parametrize("task,sizes", SIZES, ids=[f"{t}-{s}" for t, s in SIZES])
def test_the_start_views_show_every_object_the_task_starts_with(task, sizes):
    world = make_world(task, 0, sizes)
    view, size = start_framing(world)
    wanted, seen = _shown(world, view, size)
    assert wanted <= seen, sorted(wanted - seen)


def test_the_tasks_own_view_is_kept_where_it_frames_everything():
    world = make_world("cup-pick-place", 0, {"cups": 5})
    assert start_framing(world) == (world.start_view, (320, 240))


@pytest.mark.parametrize("cups", [6, 7, 8])
def test_the_box_beside_a_wide_table_is_in_the_first_observation(cups):
    world = make_world("cup-pick-place", 0, {"cups": cups})
    wanted, seen = _shown(world, world.start_view, (320, 240))
    assert "box1" not in seen  # looking at the table, the box is out of view
    assert start_framing(world) == (Viewpoint("body", None), (320, 240))  # standing back frames it
    env = RobotEnv("cup-pick-place", {"cups": cups}, EnvConfig(render=False))
    env.reset(seed=0)
    assert "box1" in env._seen  # seen from the start, so no look is spent finding it
    env.close()
