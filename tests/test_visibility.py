"""Visibility without rendering follows the cameras, as the rendered masks do."""

from __future__ import annotations

import pytest

from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.tasks.scene import Viewpoint
from bklva.envs.visibility import visible_bodies
from bklva.app.episode import run_task
from bklva.tasks.world import scene_state

pytest.importorskip("pybullet")

TASKS = ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight")


def _rendered(renderer, scene, view, min_pixels):
    return {cam.name: {n for n in cam.visible_objects(min_pixels) if ":" not in n}
            for cam in renderer.render(scene, view)}


@pytest.mark.parametrize("task", TASKS)
def test_no_render_visibility_matches_the_rendered_masks_along_an_episode(task):
    from bklva.envs.render import Renderer

    actions = [s.action for s in run_task(task, seed=1, render=False, compute_optimal=False).episode.steps]
    env = RobotEnv(task, config=EnvConfig(render=False))
    env.reset(seed=1)
    cfg = env.config
    with Renderer(cfg.width, cfg.height) as renderer:
        for i in range(len(actions) + 1):
            scene = scene_state(env.world, env.hidden_state, env._view)
            rays = visible_bodies(scene, env._view, width=cfg.width, height=cfg.height, min_pixels=cfg.min_pixels)
            masks = _rendered(renderer, scene, env._view, cfg.min_pixels)
            for cam in ("body", "hand"):
                assert set(rays[cam]) == masks[cam], (task, i, cam)
            if i < len(actions):
                env.step(actions[i])
    env.close()


def test_an_object_outside_every_view_is_not_visible_and_the_oracle_says_nothing_of_it():
    env = RobotEnv("empty-cup-removal", {"cups": 4, "tables": 2}, EnvConfig(render=False))
    obs = env.reset(seed=0)
    # Turn to look closely at one cup from above: the far table's cups leave the views.
    cup = sorted(o.name for o in env.world.objects if o.type == "cup")[0]
    env._view = Viewpoint("hand_top", cup)
    obs = env._observe(None)
    scene = scene_state(env.world, env.hidden_state, env._view)
    views = visible_bodies(scene, env._view)
    in_view = set().union(*views.values())
    assert in_view < {b.name for b in scene.bodies if b.visible}  # some bodies are out of view
    named = {arg for atom in env.oracle_channel().view.ground_truth for arg in atom.args} - {"robot"}
    assert named <= in_view, named - in_view
    env.close()


@pytest.mark.parametrize("cups", [6, 7, 8])
def test_a_perfect_perceiver_takes_the_shortest_way_on_wide_tables(cups):
    # The box stands beside a table that grows with the cups: the start views frame it too, so
    # no action is spent looking for where the cups go.
    r = run_task("cup-pick-place", seed=0, sizes={"cups": cups}, render=False)
    assert r.success and r.spl == pytest.approx(1.0)
