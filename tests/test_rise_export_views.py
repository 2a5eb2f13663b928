"""Exported RISE datasets with extra views: a look at a position brings images the state's own views lack."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bklva.envs.rise import RiseEnv, check_rise, export_rise, load_rise
from bklva.errors import BklvaError

pytest.importorskip("pybullet")

TASK = "cup-pick-place"


@pytest.fixture(scope="module")
def plan():
    from bklva.app.episode import run_task

    return [s.action for s in run_task(TASK, seed=0, render=False).episode.steps]


def _export(folder, plan, n, **kw):
    return export_rise(TASK, folder, seed=0, depth=True, max_states=40, trajectories=[plan], extra_views=n,
                       **kw)


def test_extra_views_are_other_viewpoints_with_a_camera_model(tmp_path, plan):
    said = []
    _export(tmp_path / "x", plan, 2, log=said.append)
    _export(tmp_path / "o", plan, 0)
    assert "and 2 extra views" in said[-1]
    assert check_rise(tmp_path / "x").problems == ()  # the dataset's own check passes
    with_extras = json.loads((tmp_path / "x" / "rise.json").read_text())
    without = json.loads((tmp_path / "o" / "rise.json").read_text())
    for s, s0 in zip(with_extras["states"], without["states"], strict=True):
        ordinary = [v for v in s["views"] if not v.get("extra")]
        extras = [v for v in s["views"] if v.get("extra")]
        # The ordinary views, and everything else about the state, are those of an export without extras.
        assert ordinary == s0["views"] and {**s, "views": ordinary} == s0
        assert [v["camera"] for v in ordinary] == ["body", "hand"] and len(extras) == 2
        assert all(np.shape(v["intrinsics"]) == (3, 3) and np.shape(v["pose"]) == (4, 4) for v in extras)
        poses = [np.array(v["pose"]) for v in s["views"]]
        assert all(not np.allclose(a, b) for i, a in enumerate(poses) for b in poses[i + 1:])  # each its own place
    assert not any(v.get("extra") for s in without["states"] for v in s["views"])
    env = RiseEnv(tmp_path / "x")
    assert [c.name for c in env.reset().cameras] == ["body", "hand"]  # extras stay out of the ordinary observation
    with pytest.raises(BklvaError, match="extra_views must be at least 0"):
        _export(tmp_path / "bad", plan, -1)


def test_a_look_at_a_position_in_an_export_shows_a_view_not_shown_before(tmp_path, plan):
    _export(tmp_path / "ds", plan, 1)
    env = RiseEnv(load_rise(tmp_path / "ds"))
    shown = [c.rgb for c in env.reset().cameras]
    obs, info = env.step("(lookatposition robot cup1)")  # the dataset's own name: where its views place it
    assert info.legal and "not shown before" in info.note
    (cam,) = obs.cameras
    assert cam.name == "overview" and not any(np.array_equal(cam.rgb, rgb) for rgb in shown)  # new images
    _, info = env.step("(lookatposition robot cup1)")
    assert "no new evidence" in info.note  # every view of the state has now been shown


@pytest.mark.parametrize("n", [0, 1])
def test_an_agent_that_looks_at_positions_gets_new_images_only_from_extra_views(tmp_path, plan, n):
    # False points found tentative objects; the agent looks at their positions. Without extra views
    # every such look repeats the state's images, and the record says so; with one, the first look
    # in a state shows a view not shown before.
    from bklva.app.episode import run_task
    from bklva.app.registry import ModelOptions, Perception, build_perception
    from bklva.perception.oracle import NoiseModel

    _export(tmp_path / "ds", plan, n)
    perceiver, server = build_perception(Perception(scripted_pointing="false=2"), ModelOptions(), NoiseModel(seed=3))
    try:
        r = run_task(None, rise=load_rise(tmp_path / "ds"), perceiver=perceiver, pointing_server=server,
                     compute_optimal=False, max_steps=40)
    finally:
        server.close()
    assert r.success, r.reason
    looks = [s.perception["environment"] for s in r.episode.steps if s.action.startswith("(lookatposition ")]
    assert looks
    if n == 0:
        assert all("no new evidence" in note for note in looks)
    else:
        assert "not shown before" in looks[0] and "'overview'" in looks[0]
