"""Large generated scenes get a camera resolution at which their start views show every object."""

from bklva.envs.visibility import framing_resolution, visible_bodies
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
