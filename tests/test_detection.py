"""Objects found by a model: pointing, masks, positions, association, the world resolving the agent's names.

Pointing goes through the scripted pointing server (bklva.envs.pointing_server), a
real OpenAI-compatible HTTP server on 127.0.0.1 started here, which answers from the
rendered segmentation: a stand-in for Molmo, whose weights are not on this machine.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import bklva.envs.robot as robot_env
from bklva.cli import main
from bklva.envs.pointing_server import FeedingEnv, ScriptedPointing, ScriptedPointingServer
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.errors import ModelError
from bklva.app.episode import run_task
from bklva.models.client import OpenAIChat
from bklva.models.types import ModelConfig
from bklva.observation import CameraFrame, Observation, Referent
from bklva.perception.masks import decode_mask, encode_mask
from bklva.perception.oracle import NoiseModel, OraclePerceiver
from bklva.perception.pointing import PointingDetector, parse_points
from bklva.perception.vlm import image_data_url
from bklva.tasks import task_spec
from reach import renamed_world


def _chat(url):
    return OpenAIChat(ModelConfig(model="scripted-pointing", base_url=url, api_key="none", timeout=120, max_retries=0),
                      use_cache=False)


@pytest.fixture
def server():
    with ScriptedPointingServer(ScriptedPointing()) as s:
        yield s


def _first_obs(task="cup-pick-place", seed=0, server=None):
    env = RobotEnv(task)
    obs = env.reset(seed=seed)
    if server is not None:
        masks = {m.camera: m for m in env.oracle_channel().view.masks}
        for f in obs.cameras:
            server.register(f, env.world.types, masks[f.name])
    return env, obs


# -- parsing and masks ------------------------------------------------------------------


def test_points_parsed_strictly_with_reasons():
    problems = []
    pts = parse_points('<point x="50" y="50">cup</point><point x="abc" y="1">cup</point>'
                       '<point x="120" y="5">cup</point><points alt="x">x</points><point x="nan" y="3">c</point>',
                       101, 101, problems)
    assert [(p.u, p.v) for p in pts] == [(50.0, 50.0)]
    assert len(problems) == 4 and any("outside the image" in p for p in problems)
    assert parse_points(None, 10, 10) == [] and parse_points("no tags at all", 10, 10) == []


def test_mask_codes_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = rng.random((30, 40)) < 0.3
        box, rle = encode_mask(m)
        assert np.array_equal(decode_mask(box, rle, m.shape), m)
    assert encode_mask(np.zeros((4, 4), bool)) == ((0, 0, 0, 0), ())


# -- the detector --------------------------------------------------------------------


def test_detector_finds_the_objects_without_reading_the_segmentation(server):
    env, obs = _first_obs(server=server)
    # An observation has no segmentation to read: only images, depth, intrinsics and pose.
    assert all(set(vars(f)) == {"name", "rgb", "depth", "intrinsics", "pose"} for f in obs.cameras)
    found = PointingDetector(_chat(server.base_url)).detect(obs)
    assert all(d.name == "" for d in found)  # a model proposes no names
    kinds = sorted(d.type for d in found)
    assert kinds == ["cup", "cup", "receptacle", "surface"]
    places, _ = env.places()
    for d in found:
        if d.type == "cup":  # each cup is located within a few centimetres of a real cup
            assert min(np.linalg.norm(np.subtract(places[c].centre, d.position)) for c in ("cup1", "cup2")) < 0.08
        assert d.sightings and d.sightings[0].rle


def test_points_on_empty_depth_and_failing_endpoints_give_no_detection():
    class Reply:
        accounting = None

        def __init__(self, text):
            self.text = text

        def chat(self, messages, **kw):
            return type("R", (), {"text": self.text})()

    depth = np.full((20, 20), 30.0, np.float32)  # nothing hit anywhere (beyond the far plane)
    frame = CameraFrame("body", np.zeros((20, 20, 3), np.uint8), depth,
                        np.array([[20.0, 0, 10], [0, 20.0, 10], [0, 0, 1]]), np.eye(4))
    obs = Observation((frame,), frozenset())
    det = PointingDetector(Reply('<point x="50" y="50">cup</point>'), {"cup": "cup"})
    assert det.detect(obs) == ()
    assert "empty depth" in det.last["rejected"][0]["reason"]

    with ScriptedPointingServer() as s:
        url = s.base_url
    det = PointingDetector(_chat(url), {"cup": "cup"})  # the server is gone: every request fails
    with pytest.raises(ModelError, match="answered none"):
        det.detect(obs)
    assert det.last["errors"]


def test_scripted_server_misses_jitters_and_invents_points():
    env, obs = _first_obs()
    frame, masks = obs.cameras[0], env.oracle_channel().view.masks[0]

    msg = [{"role": "user", "content": [{"type": "text", "text": "Point to every cup in the image."},
                                        {"type": "image_url", "image_url": {"url": image_data_url(frame.rgb)}}]}]
    answers = {}
    for cfg in (ScriptedPointing(), ScriptedPointing(miss=1.0), ScriptedPointing(jitter=20, seed=1),
                ScriptedPointing(miss=1.0, false_points=40, seed=2)):
        with ScriptedPointingServer(cfg) as s:
            s.register(frame, env.world.types, masks)
            answers[cfg] = _chat(s.base_url).chat(msg).text
    exact, none, jittered, invented = answers.values()
    assert len(parse_points(exact, 320, 240)) == 2
    assert none == "There are none."
    assert parse_points(jittered, 320, 240) != parse_points(exact, 320, 240)
    assert len(parse_points(invented, 320, 240)) >= 1  # some of the 40 false points fall under "cup"


# -- the world resolves the agent's names ---------------------------------------------


def test_acting_on_a_phantom_is_illegal_with_a_reason():
    env, obs = _first_obs()
    places, _ = env.places()
    facts = env.resolve({"mycup": Referent("cup", places["cup2"].centre), "ghost": Referent("cup", (5.0, 5.0, 0.1)),
                         "tbl": Referent("surface", places["table1"].centre)})
    assert any(a.pred == "inhandview" and a.args == ("robot", "mycup") for a in facts)
    assert not any("cup2" in a.args for a in facts)  # only the agent's names come back
    _, info = env.step("(pickobjectfromtop robot ghost tbl)")
    assert not info.legal and "ghost names nothing in the world" in info.reason
    obs, info = env.step("(pickobjectfromtop robot mycup tbl)")
    assert info.legal and "cup2" in env.hidden_state.__str__()
    assert any(a.pred == "holding" and a.args[1] == "cup2" for a in env.hidden_state)


@pytest.mark.parametrize("task", ["cup-pick-place", "drawer-cleaning"])
def test_the_agents_object_names_are_its_own(task, monkeypatch, tmp_path):
    made = robot_env.make_world
    keep = set(task_spec(task).named)
    monkeypatch.setattr(robot_env, "make_world", lambda *a, **k: renamed_world(made(*a, **k), keep))
    with ScriptedPointingServer() as srv:
        p = OraclePerceiver(NoiseModel(), detector=PointingDetector(_chat(srv.base_url)))
        r = run_task(task, seed=0, perceiver=p, pointing_server=srv, out_dir=tmp_path / "run")
    assert r.success, r.reason
    names = {o.name for o in r.episode.belief.objects}
    assert names and not any(n.startswith("w_") for n in names)
    record = (tmp_path / "run" / "episode.jsonl").read_text()
    assert not re.search(r"\bw_", record)  # no world name in anything the agent recorded
    lines = [json.loads(x) for x in record.splitlines()]
    steps = [x for x in lines if x["type"] == "step"]
    assert any(s["perception"]["detections"] for s in steps)
    assert all(d["sightings"] for s in steps for d in s["perception"]["detections"])
    assert r.identities["precision"] > 0 and r.identities["recall"] > 0


def test_oracle_detector_path_is_unchanged():
    # The simulator's masks keep the world's names; nothing is declared to the environment.
    r = run_task("cup-pick-place", seed=0, render=False)
    assert r.success and r.executed == 4 and r.identities is None


def test_cli_runs_with_the_scripted_pointer(tmp_path, capsys):
    rc = main(["run", "cup-pick-place", "--scripted-pointing", "jitter=0", "--quiet", "--json", str(tmp_path / "s.json")])
    assert rc == 0
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["success"] and doc["identities"]["precision"] == 1.0


def test_cli_refuses_bad_pointing_options(capsys):
    assert main(["run", "cup-pick-place", "--scripted-pointing", "miss=2"]) == 2
    assert "miss must be a probability" in capsys.readouterr().err
    assert main(["run", "cup-pick-place", "--detector", "model"]) == 2
    assert main(["run", "cup-pick-place", "--scripted-pointing", "", "--no-render"]) == 2


def test_a_pointer_that_never_answers_ends_the_episode_stuck():
    with ScriptedPointingServer() as s:
        url = s.base_url
    p = OraclePerceiver(NoiseModel(), detector=PointingDetector(_chat(url)))
    r = run_task("cup-pick-place", seed=0, perceiver=p, compute_optimal=False)
    assert not r.success and r.reason.startswith("stuck: model error")


def test_feeding_env_passes_through():
    with ScriptedPointingServer() as s:
        env = FeedingEnv(RobotEnv("cup-pick-place", config=EnvConfig()), s)
        env.reset(seed=0)
        assert env.world.task == "cup-pick-place" and len(s._frames) == 2


def test_rise_dataset_resolves_the_agents_names_by_position(tmp_path):
    from bklva.envs.rise import RiseEnv, export_rise, load_rise

    plan = [s.action for s in run_task("cup-pick-place", seed=0, render=False).episode.steps]
    export_rise("cup-pick-place", tmp_path / "ds", seed=0, depth=True, max_states=40, trajectories=[plan])
    ds = load_rise(tmp_path / "ds")
    env = RiseEnv(ds)
    obs = env.reset()
    places = env._places
    assert {"cup1", "cup2", "table1"} <= set(places)  # located from the views' masks and depth
    facts = env.resolve({"c": Referent("cup", places["cup1"].centre), "t": Referent("surface", places["table1"].centre),
                         "nothing": Referent("cup", (9.0, 9.0, 9.0))})
    assert env.resolve_name("c") == "cup1" and env.resolve_name("nothing") is None
    assert all("cup1" not in a.args for a in facts)
    _, info = env.step("(pickobjectfromtop robot nothing t)")
    assert not info.legal and "names nothing" in info.reason
    # A whole episode with the model detector: the dataset's images, the agent's own names.
    with ScriptedPointingServer() as srv:
        p = OraclePerceiver(NoiseModel(), detector=PointingDetector(_chat(srv.base_url)))
        r = run_task(None, rise=ds, perceiver=p, pointing_server=srv)
    assert r.success, r.reason
    assert r.identities is None or r.identities["precision"] == 1.0


class _YesVLM:
    """An OpenAI-compatible server on 127.0.0.1 that answers every numbered predicate question Yes
    and keeps every prompt it was sent (to check which names reached the model)."""

    def __init__(self):
        import http.server
        import threading

        self.prompts: list[str] = []
        outer = self

        class H(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def do_POST(self):
                req = json.loads(self.rfile.read(int(self.headers.get("Content-Length") or 0)))
                content = req["messages"][-1]["content"]
                text = content if isinstance(content, str) else "".join(p.get("text", "") for p in content)
                outer.prompts.append(text)
                asked = text.split("Actual questions", 1)[-1]
                n = len(re.findall(r"^\d+\. ", asked, re.M))
                reply = "\n".join(f"{k}. It looks so. [Yes]" for k in range(1, n + 1))
                body = json.dumps({"id": "x", "object": "chat.completion", "created": 0, "model": "yes",
                                   "choices": [{"index": 0, "message": {"role": "assistant", "content": reply},
                                                "finish_reason": "stop"}],
                                   "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *a):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.base_url = f"http://127.0.0.1:{self.httpd.server_port}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def test_vlm_run_from_the_command_line_sends_only_the_agents_names(tmp_path, monkeypatch):
    made = robot_env.make_world
    keep = set(task_spec("cup-pick-place").named)
    monkeypatch.setattr(robot_env, "make_world", lambda *a, **k: renamed_world(made(*a, **k), keep))
    monkeypatch.setenv("BKLVA_CACHE", str(tmp_path / "cache"))
    vlm = _YesVLM()
    try:
        rc = main(["run", "cup-pick-place", "--perceiver", "vlm", "--model", "yes", "--base-url", vlm.base_url,
                   "--scripted-pointing", "", "--samples", "1", "--max-steps", "6", "--quiet", "--out",
                   str(tmp_path / "run")])
    finally:
        vlm.close()
    assert rc in (0, 1)  # a whole episode, ended with an outcome either way
    assert vlm.prompts and not any(re.search(r"\bw_", p) for p in vlm.prompts)
    assert any("cup1:cup" in p for p in vlm.prompts)  # questions name the agent's own objects, typed
    assert not re.search(r"\bw_", (tmp_path / "run" / "episode.jsonl").read_text())


def test_in_process_models_without_their_extras_are_one_clear_error(tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("transformers") is not None:
        pytest.skip("transformers is installed here: the extras are present")
    assert main(["run", "cup-pick-place", "--pointer-path", str(tmp_path)]) == 2
    assert "'molmo' extra" in capsys.readouterr().err
    assert main(["run", "cup-pick-place", "--scripted-pointing", "", "--sam-path", str(tmp_path)]) == 2
    assert "'sam' extra" in capsys.readouterr().err


# -- association, one decision at a time ----------------------------------------------


def _belief(objects, facts=(), log_odds=None):
    """What a belief of ``objects`` knows at the default threshold (association reads knowledge)."""
    from bklva.belief.robot import RobotBelief

    return RobotBelief(tuple(objects), frozenset(facts), log_odds or {}).at(0.95)


def _det(typ, pos, desc=None):
    from bklva.perception.base import Detection

    return Detection("", typ, desc or typ, pos, 0.03)


def _camera(pose_z: float = 0.0):
    """A camera at (0, 0, pose_z) looking along +z at a wall 5 m away."""
    pose = np.eye(4)
    pose[2, 3] = pose_z
    return CameraFrame("body", np.zeros((100, 100, 3), np.uint8), np.full((100, 100), 5.0, np.float32),
                       np.array([[50.0, 0, 50], [0, 50.0, 50], [0, 0, 1]]), pose)


def test_association_names_gates_and_keeps_held_and_hidden_objects():
    from bklva.belief.robot import BeliefObject, associate
    from bklva.pddl.model import Atom

    a = associate([], [_det("receptacle", (1, 0, 2)), _det("cup", (0, 0, 2)), _det("cup", (0.3, 0, 2))], 0,
                  belief=_belief([]), named={"box1": "receptacle"})
    assert sorted(a.new) == ["box1", "cup1", "cup2"]  # the goal's name, then the agent's own
    objs = list(a.objects)
    # Within the gate: the same cup; beyond it: a new one.
    b = associate(objs, [_det("cup", (0.05, 0, 2)), _det("cup", (0.9, 0, 2))], 1, belief=_belief(objs), named={})
    assert b.alias["#0"] == "cup1" and b.new == ("cup3",)
    # A held cup is not matched by where it was; a block shut in a closed drawer is not expected.
    held = [BeliefObject("cup1", "cup", "cup", (0, 0, 2), 0, 0.03, 1), BeliefObject("drawer1", "drawer", "drawer", (2, 0, 2)),
            BeliefObject("block1", "block", "block", (2, 0, 2), 0, 0.03, 1)]
    bel = _belief(held, {Atom("holding", ("robot", "cup1"))}, {Atom("inside", ("block1", "drawer1")): 10.0})
    c = associate(held, [_det("cup", (0.02, 0, 2)), _det("block", (2.0, 0, 2))], 2, belief=bel, cameras=(_camera(),),
                  named={})
    assert "cup1" not in dict(c.alias).values() and c.new == ("cup2", "block2")
    assert not [d for d in c.decisions if d["decision"] == "missed" and d["object"] == "block1"]


def test_a_false_detection_is_dropped_after_misses_in_two_views():
    from bklva.belief.robot import associate

    a = associate([], [_det("cup", (0.0, 0.0, 2.0))], 0, belief=_belief([]), named={})
    objs = a.objects
    b = associate(objs, [], 1, belief=_belief(objs), cameras=(_camera(),), named={})
    assert [d["decision"] for d in b.decisions] == ["missed"] and b.objects
    same = associate(b.objects, [], 2, belief=_belief(b.objects), cameras=(_camera(),), named={})
    assert not same.dropped  # the same view again is not a second miss
    other = associate(same.objects, [], 3, belief=_belief(same.objects), cameras=(_camera(0.5),), named={})
    assert other.dropped == ("cup1",) and not other.objects


def test_snapping_near_the_image_edge_stays_inside_it():
    depth = np.full((20, 20), 30.0, np.float32)
    depth[5:8, 5:8] = 1.0
    frame = CameraFrame("body", np.zeros((20, 20, 3), np.uint8), depth,
                        np.array([[20.0, 0, 10], [0, 20.0, 10], [0, 0, 1]]), np.eye(4))
    det = PointingDetector(None, {"cup": "cup"})
    from bklva.perception.pointing import Point

    for u, v in ((19.6, 19.6), (0.0, 19.4), (19.5, 0.2)):  # every offset that rounds past the edge is skipped
        det._snap(frame, "cup", Point("cup", u, v), 0.16)


def test_a_body_cut_by_the_image_edge_matches_what_is_known_but_founds_nothing_new():
    import dataclasses as dc

    from bklva.belief.robot import associate

    known = associate([], [_det("drawer", (0, 0, 0.2))], 0, belief=_belief([]), named={})
    objs = list(known.objects)
    edge = dc.replace(_det("drawer", (0.1, 0, 0.2)), partial=True)
    far = dc.replace(_det("drawer", (3.0, 0, 0.2)), partial=True)
    a = associate(objs, [edge, far], 1, belief=_belief(objs), named={})
    assert a.alias["#0"] == "drawer1" and a.new == ()
    assert any(d["decision"] == "ignored" and "image edge" in d["note"] for d in a.decisions)


# -- object existence as a belief ---------------------------------------------------------------


def _seen(typ, pos, camera="body"):
    from bklva.perception.base import Detection, Sighting

    return Detection("", typ, typ, pos, 0.03, (Sighting(camera, 50.0, 50.0, typ),))


def test_the_existence_model_weighs_hits_and_misses_and_refuses_bad_rates():
    import math

    from bklva.belief.evidence import probability
    from bklva.belief.objects import CERTAIN, ExistenceModel
    from bklva.errors import BklvaError

    m = ExistenceModel()
    assert probability(m.founding()) == pytest.approx(0.8)
    assert m.hit == pytest.approx(math.log(0.75 / 0.1)) and m.against == pytest.approx(math.log(0.25 / 0.9))
    assert probability(m.founding(views=2)) > 0.95  # both cameras at once: known at the default confidence
    assert probability(m.founding(score=0.3)) == pytest.approx(0.3)  # the detector's own score where it gives one
    assert CERTAIN.founding() == math.inf and ExistenceModel.for_pointing(0.1, 0) is CERTAIN
    assert ExistenceModel.for_pointing(0.4, 1).miss == 0.4 and ExistenceModel.for_pointing(0.0, 2).miss == 0.25
    for bad in (dict(prior=0.0), dict(prior=1.5), dict(miss=1.0), dict(false=float("nan")), dict(miss="x")):
        with pytest.raises(BklvaError):
            ExistenceModel(**bad)


def test_a_tentative_object_is_confirmed_by_another_view_and_then_takes_the_goals_name():
    from bklva.belief.association import confirm_names
    from bklva.belief.objects import ExistenceModel
    from bklva.belief.robot import RobotBelief, associate, tentative_at

    m = ExistenceModel()
    a = associate([], [_seen("receptacle", (0.0, 0.0, 2.0))], 0, belief=_belief([]), cameras=(_camera(),),
                  named={"box1": "receptacle"}, existence=m)
    # Not yet known to exist: the agent's own name, so a phantom never takes the goal's.
    assert a.new == ("receptacle1",) and tentative_at(a.objects, 0.95) == {"receptacle1"}
    assert RobotBelief(a.objects, tentative=tentative_at(a.objects, 0.95)).types == {"robot": "robot"}
    same = associate(a.objects, [_seen("receptacle", (0.0, 0.0, 2.0))], 1, belief=_belief(a.objects),
                     cameras=(_camera(),), named={"box1": "receptacle"}, existence=m)
    assert tentative_at(same.objects, 0.95) == {"receptacle1"}  # the same view again: no new evidence
    other = associate(same.objects, [_seen("receptacle", (0.0, 0.0, 2.0))], 2, belief=_belief(same.objects),
                      cameras=(_camera(0.5),), named={"box1": "receptacle"}, existence=m)
    assert not tentative_at(other.objects, 0.95)
    renamed, renames = confirm_names(other, frozenset({"receptacle1"}), {"box1": "receptacle"})
    assert renames == {"receptacle1": "box1"} and [o.name for o in renamed.objects] == ["box1"]
    assert renamed.alias["#0"] == "box1"


def test_a_phantom_fades_below_the_floor_and_is_dropped_with_the_reason():
    from bklva.belief.objects import BeliefObject, ExistenceModel
    from bklva.belief.robot import associate

    m = ExistenceModel()
    # Seen three times from one view (no new evidence after the first), then missed in new views.
    o = BeliefObject("cup1", "cup", "cup", (0.0, 0.0, 0.5), 0, 0.03, 3, existence=-2.0, confirmed=False)
    a = associate([o], [], 1, belief=_belief([o]), cameras=(_camera(),), named={}, existence=m)
    assert a.dropped == ("cup1",) and not a.objects
    assert "a phantom: existence P=" in a.why_dropped["cup1"] and "floor 0.050" in a.why_dropped["cup1"]
    # One known to exist once stays known (and planned with) while its odds stay above a first
    # detection's; missed below them it is tentative again (not dropped until the floor).
    k = BeliefObject("cup2", "cup", "cup", (0.0, 0.0, 0.5), 0, 0.03, 3, existence=3.0, confirmed=True)
    b = associate([k], [], 1, belief=_belief([k]), cameras=(_camera(),), named={}, existence=m)
    assert not b.dropped and b.objects[0].existence > m.founding() and b.objects[0].confirmed
    k2 = dataclasses.replace(k, existence=2.0)
    c = associate([k2], [], 1, belief=_belief([k2]), cameras=(_camera(),), named={}, existence=m)
    assert not c.dropped and c.objects[0].existence < m.founding() and not c.objects[0].confirmed
    assert any(d["decision"] == "doubted" for d in c.decisions)
    # Too small in the image to be missed (2 m away, a few pixels across), or pointed at and rejected
    # by the mask stage: no evidence against it.
    far = dataclasses.replace(o, position=(0.0, 0.0, 2.0))
    assert associate([far], [], 1, belief=_belief([far]), cameras=(_camera(),), named={}, existence=m).objects
    rejected = ({"camera": "body", "type": "cup", "u": 52.0, "v": 49.0, "reason": "the mask is cut by the image edge"},)
    assert associate([o], [], 1, belief=_belief([o]), cameras=(_camera(),), named={}, existence=m,
                     pointed=rejected).objects


def test_the_simulator_looks_at_a_declared_position_even_where_nothing_is():
    env = RobotEnv("cup-pick-place", config=EnvConfig(render=False, agent_names=True))
    env.reset(seed=0)
    env.resolve({"cup9": Referent("cup", (0.3, 2.5, 0.8))})  # no cup there: a phantom
    obs, info = env.step("(lookatposition robot cup9)")
    assert info.legal and env._view.point == (0.3, 2.5, 0.8)
    _, info = env.step("(movetohandviewobject robot cup9)")
    assert not info.legal and "names nothing in the world" in info.reason
    for bad, why in (("(lookatposition robot cup7)", "not an object the agent has declared"),
                     ("(lookatposition cup9)", "wrong arguments")):
        _, info = env.step(bad)
        assert not info.legal and why in info.reason


class _PhantomDetector:
    """A pointer that only ever points where nothing is: one fresh place per call, one camera each."""

    own_names = True

    def __init__(self):
        self.calls = 0
        self.last = {}

    def detect(self, observation):
        from bklva.perception.base import Detection, Sighting

        self.calls += 1
        return (Detection("", "cup", "cup", (1.0 * self.calls, 3.0, 0.8), 0.03, (Sighting("body", 5.0, 5.0, "cup"),)),)


def test_a_detector_that_only_makes_phantoms_never_makes_the_agent_act_and_ends_stuck():
    from bklva.agent.robot import RobotAgent, RobotAgentConfig
    from bklva.belief.objects import ExistenceModel
    from bklva.tasks import task_goal

    perceiver = OraclePerceiver(detector=_PhantomDetector())
    env = RobotEnv("cup-pick-place", config=EnvConfig(render=False, agent_names=True))
    perceiver.connect(env.oracle_channel())
    agent = RobotAgent(task_goal("cup-pick-place"), perceiver, config=RobotAgentConfig(existence=ExistenceModel()))
    agent.named_objects = {"box1": "receptacle"}
    episode = agent.run(env, seed=0)
    assert not episode.success and episode.reason.startswith("stuck: no object could be confirmed to exist")
    assert all(s.legal for s in episode.steps)
    assert episode.steps and all(s.action.startswith("(lookatposition robot ") for s in episode.steps)


def test_false_points_never_make_the_agent_act_on_a_phantom():
    from bklva.app.registry import ModelOptions, Perception, build_perception

    noise = NoiseModel(seed=3)
    perceiver, server = build_perception(Perception(scripted_pointing="false=2"), ModelOptions(), noise)
    try:
        r = run_task("cup-pick-place", seed=3, noise=noise, perceiver=perceiver, pointing_server=server,
                     compute_optimal=False, max_steps=40)
    finally:
        server.close()
    assert perceiver.detector.existence.prior < 1  # the server states its false points: detections are evidence
    assert all(s.legal for s in r.episode.steps), r.reason
    assert r.success and not r.wrong_beliefs, (r.reason, r.wrong_beliefs)
    looks = [s.action for s in r.episode.steps if s.action.startswith("(lookatposition ")]
    assert looks and "left out of the goal" in r.reason  # the phantoms were looked at, never acted on


def test_a_view_counts_once_whatever_came_between_and_far_sightings_weigh_less():
    from bklva.belief.objects import ExistenceModel
    from bklva.belief.robot import associate

    m = ExistenceModel()
    a = associate([], [_seen("scale", (0.0, 0.0, 2.0))], 0, belief=_belief([]), cameras=(_camera(),),
                  named={}, existence=m)
    b = associate(a.objects, [_seen("scale", (0.0, 0.0, 2.0))], 1, belief=_belief(a.objects),
                  cameras=(_camera(0.5),), named={}, existence=m)
    again = associate(b.objects, [_seen("scale", (0.0, 0.0, 2.0))], 2, belief=_belief(b.objects),
                      cameras=(_camera(),), named={}, existence=m)
    # The first view again, after another: the same images, so the same (sticky) point: no evidence.
    assert again.objects[0].existence == pytest.approx(b.objects[0].existence)
    assert b.objects[0].existence == pytest.approx(m.founding() + m.hit)
    # A point on the same body a third of a metre off is weaker evidence than one where it was.
    far = associate(a.objects, [_seen("scale", (0.3, 0.0, 2.0))], 1, belief=_belief(a.objects),
                    cameras=(_camera(0.5),), named={}, existence=m)
    assert m.founding() < far.objects[0].existence < b.objects[0].existence
    assert m.hit_at(0.1, 0.2) == pytest.approx(m.hit) and m.hit_at(0.4, 0.2) == pytest.approx(math.log(0.75 / 0.4))
    assert m.hit_at(2.0, 0.2) == pytest.approx(0.0)  # anywhere at all: no evidence (capped, never against)


def test_an_object_put_down_moves_only_where_two_views_agree():
    from bklva.belief.objects import BeliefObject, ExistenceModel
    from bklva.belief.robot import associate
    from bklva.pddl.model import Atom

    m = ExistenceModel()
    box = BeliefObject("box1", "receptacle", "receptacle", (0.0, 0.0, 2.0), 0, 0.1, 3)
    cup = BeliefObject("cup1", "cup", "cup", None, 0, 0.03, 3)
    facts = {Atom("inside", ("cup1", "box1"))}
    a = associate([box, cup], [_seen("cup", (0.3, 0.0, 2.0))], 5, belief=_belief([box, cup], facts),
                  cameras=(_camera(),), named={}, existence=m)
    c = {o.name: o for o in a.objects}["cup1"]
    assert c.predicted and c.position == (0.0, 0.0, 2.0) and c.candidate[:3] == (0.3, 0.0, 2.0)
    # Another view, elsewhere: still where it was put; the same place from another view: taken.
    b = associate(a.objects, [_seen("cup", (-0.3, 0.0, 2.0))], 6, belief=_belief(a.objects, facts),
                  cameras=(_camera(0.5),), named={}, existence=m)
    c = {o.name: o for o in b.objects}["cup1"]
    assert c.predicted and c.candidate[:3] == (-0.3, 0.0, 2.0)
    d = associate(b.objects, [_seen("cup", (-0.29, 0.0, 2.0))], 7, belief=_belief(b.objects, facts),
                  cameras=(_camera(0.25),), named={}, existence=m)
    c = {o.name: o for o in d.objects}["cup1"]
    assert not c.predicted and c.position == (-0.29, 0.0, 2.0) and not c.candidate
    # Where every detection is an object (the simulator's masks), the first sighting places it, as before.
    e = associate([box, cup], [_seen("cup", (0.3, 0.0, 2.0))], 5, belief=_belief([box, cup], facts),
                  cameras=(_camera(),), named={})
    assert {o.name: o for o in e.objects}["cup1"].position == (0.3, 0.0, 2.0)


@pytest.fixture(scope="module")
def detection_benchmark():
    folder = Path(__file__).resolve().parent.parent / "benchmarks"
    sys.path.insert(0, str(folder))  # the script imports its neighbour _page
    spec = importlib.util.spec_from_file_location("bklva_detection_benchmark", folder / "detection.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_recorded_no_noise_episode_runs_again_as_recorded(detection_benchmark, capsys):
    # One short episode (cup-pick-place, seed 0, no pointing noise) of docs/data/detection.json again,
    # through the script's own --check: every recorded field the same.
    data = Path(__file__).resolve().parent.parent / "docs" / "data" / "detection.json"
    code = detection_benchmark.main(["--check", str(data), "--cells", "0,0,0", "--tasks", "cup-pick-place",
                                     "--seeds", "1"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "(0, 0.0, 0) cup-pick-place: 1 episodes, all as recorded" in out
    assert "0 of 1 episodes differ from the record" in out


def _results(tmp_path, rows):
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"rows": [[[0, 0.0, 0], "drawer-cleaning", rows]], "revision": "abc1234"}))
    return path


def test_the_check_says_every_recorded_field_that_differs_and_no_timing(detection_benchmark, tmp_path, monkeypatch,
                                                                         capsys):
    D = detection_benchmark
    row = {"success": True, "spl": 1.0, "precision": float("nan"), "recall": 1.0, "reason": "goal known to hold",
           "steps": 9}
    now = {0: dict(row, seconds=4.0), 1: dict(row, steps=11), 2: dict(row, success=False, reason="stuck: x")}
    monkeypatch.setattr(D, "episode", lambda task, seed, cell: dict(now[seed], seed=seed))
    # Rows without seeds lie in the order the episodes finished: matched to any equal row.
    recorded = [dict(row, steps=11), dict(row, seconds=2.5), dict(row)]
    assert D.check(_results(tmp_path, recorded), [(0, 0.0, 0)], ["drawer-cleaning"], say=lambda *a, **k: None) == 1
    assert D.main(["--check", str(_results(tmp_path, recorded)), "--cells", "0,0,0", "--tasks", "drawer-cleaning"]) == 1
    out = capsys.readouterr().out
    assert "(0, 0.0, 0) drawer-cleaning: 3 episodes, 1 differ" in out and "1 of 3 episodes differ" in out
    assert "  seed 2: no recorded episode of this cell and task is the same" in out
    assert "success True recorded, False now" in out and "reason 'goal known to hold' recorded, 'stuck: x' now" in out
    assert "seed 0" not in out and "seed 1" not in out  # the timing and the order count for nothing
    # --seeds N: only the first N seeds run again; rows that hold their seed are compared by it.
    keyed = [dict(row, seed=1, steps=11), dict(row, seed=0), dict(row, seed=2, steps=10)]
    assert D.main(["--check", str(_results(tmp_path, keyed)), "--cells", "targets", "--tasks", "drawer-cleaning",
                   "--seeds", "2"]) == 2  # the target cell 10,0.1,0 is not in the file
    assert "no recorded episodes of cell (10, 0.1, 0)" in capsys.readouterr().err
    assert D.main(["--check", str(_results(tmp_path, keyed)), "--cells", "0,0,0", "--tasks", "drawer-cleaning",
                   "--seeds", "2"]) == 0
    assert "2 episodes, all as recorded" in capsys.readouterr().out
    keyed[0]["steps"] = 9
    assert D.main(["--check", str(_results(tmp_path, keyed)), "--cells", "0,0,0", "--tasks", "drawer-cleaning"]) == 1
    out = capsys.readouterr().out
    assert "  seed 1: steps 9 recorded, 11 now" in out and "  seed 2: success True recorded, False now" in out


def test_the_check_of_a_file_it_cannot_use_is_one_line_and_exit_2(detection_benchmark, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    for text, why in (("{}", "not a results file of benchmarks/detection.py"), ("[1,", "not valid JSON")):
        bad.write_text(text)
        assert detection_benchmark.main(["--check", str(bad)]) == 2
        err = capsys.readouterr().err
        assert why in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert detection_benchmark.main(["--check", str(bad), "--cells", "10,x,0"]) == 2
    assert "--cells: '10,x,0' is not" in capsys.readouterr().err
