"""The one noise specification (``--noise``) and the error models it turns on: sticky, per-object
bias and confidence-correlated wrong answers in the oracle, the per-object miss of the scripted
pointing server, the baselines' noisy object list, and the belief's fusion per view."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from fuzz import no_hang

from bklva.app.episode import run_task
from bklva.baselines.policies import ObjectListNoise
from bklva.belief.evidence import fuse_view, logit, probability, view_log_odds
from bklva.belief.objects import Association
from bklva.belief.robot import RobotBelief, fuse_answers, update_beliefs
from bklva.cli import main
from bklva.envs.pointing_server import ScriptedPointing, ScriptedPointingServer
from bklva.errors import BklvaError
from bklva.observation import CameraFrame, Masks, Observation, OracleChannel, OracleView, views_of
from bklva.pddl.model import Atom
from bklva.perception.base import Answer
from bklva.perception.noise import NoiseSpec, NoiseSpecError, check_alone
from bklva.perception.oracle import CONFIDENT, HEDGED, NoiseModel, OraclePerceiver
from bklva.perception.vlm import image_data_url

CUP = Atom("containerempty", ("cup1",))
ON = Atom("on", ("cup1", "table1"))


# -- the specification ---------------------------------------------------------------------------


def test_a_specification_parses_once_into_every_part():
    spec = NoiseSpec.parse(" jitter=10, miss=0.1,false=1,wrong=0.1,sticky=0.1 ")
    assert (spec.jitter, spec.miss, spec.false, spec.wrong, spec.sticky) == (10.0, 0.1, 1, 0.1, 0.1)
    assert spec.points and spec.text() == "jitter=10,miss=0.1,false=1,wrong=0.1,sticky=0.1"
    assert ScriptedPointing.parse(spec.pointing_text(3)) == ScriptedPointing(10.0, 0.1, 1, 3, 0.0)
    assert spec.oracle(3) == NoiseModel(0.1, 0.0, 3, 0.1, 0.0, 0.0)
    assert spec.oracle(3, wrong=0.2).wrong == 0.2
    # Answers alone: the simulator's masks, no pointing server.
    assert not NoiseSpec.parse("wrong=0.1").points and NoiseSpec.parse("wrong=0.1").pointing_text() is None
    assert NoiseSpec.parse("jitter=0").pointing_text(0) == "jitter=0,miss=0,false=0,bias=0,seed=0"
    assert NoiseSpec.parse("") == NoiseSpec() and NoiseSpec.parse(None).text() == "none"


@pytest.mark.parametrize("text, message", [
    ("wrong", "'wrong' is not KEY=VALUE"),
    ("colour=3", "'colour=3' is not KEY=VALUE"),
    ("wrong=0.1,wrong=0.2", "wrong is given twice"),
    ("wrong=1.5", "wrong must be a rate in [0, 1], got 1.5"),
    ("miss=-0.1", "miss must be a rate in [0, 1]"),
    ("sticky=nan", "sticky must be a rate in [0, 1]"),
    ("bias=2", "bias must be a rate"),
    ("confident=1.01", "confident must be a rate"),
    ("jitter=-1", "jitter must be a number of pixels >= 0"),
    ("jitter=inf", "jitter must be a number of pixels >= 0"),
    ("jitter=x", "jitter='x' is not a number"),
    ("false=0.5", "false='0.5' is not a whole number"),
    ("false=-1", "false must be a whole number >= 0"),
    ("false=100000", "at most 1000 false points"),
    ("seed=a", "seed='a' is not a whole number"),
])
def test_a_bad_specification_is_one_error(text, message):
    with pytest.raises(NoiseSpecError) as e:
        NoiseSpec.parse(text)
    assert message in str(e.value) and "\n" not in str(e.value)


@given(st.text(max_size=60))
def test_any_text_parses_or_is_a_bklva_error(text):
    def parse():
        try:
            NoiseSpec.parse(text)
        except BklvaError as exc:
            assert str(exc).startswith("--noise")
    no_hang(parse)


def test_the_specification_stands_alone():
    spec = NoiseSpec.parse("wrong=0.1")
    check_alone(spec, 0, 0, None)
    for args in ((0.1, 0, None), (0, 0.1, None), (0, 0, "")):
        with pytest.raises(NoiseSpecError, match="drop --noise-wrong"):
            check_alone(spec, *args)


@pytest.mark.parametrize("argv", [
    ["run", "cup-pick-place", "--noise", "wrong=2"],
    ["run", "cup-pick-place", "--noise", "sticky"],
    ["run", "cup-pick-place", "--noise", "wrong=0.1", "--noise-wrong", "0.1"],
    ["run", "cup-pick-place", "--noise", "miss=0.1", "--scripted-pointing", ""],
    ["eval", "--tasks", "cup-pick-place", "--seeds", "1", "--noise", "wrong=2"],
    ["eval", "--tasks", "cup-pick-place", "--seeds", "1", "--noise", "jitter=x"],
    ["eval", "--tasks", "cup-pick-place", "--seeds", "1", "--noise", "wrong=0.1", "--noise-wrong", "0.2"],
])
def test_run_and_eval_refuse_a_bad_specification_with_one_line(tmp_path, capsys, argv):
    assert main([*argv, *(["--out", str(tmp_path / "ev"), "--no-progress"] if argv[0] == "eval" else [])]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--noise" in err and "Traceback" not in err, err
    assert not (tmp_path / "ev").exists()


def test_eval_runs_every_method_under_the_specification(tmp_path):
    out = tmp_path / "ev"
    assert main(["eval", "--tasks", "cup-pick-place", "--methods", "bklva,random", "--seeds", "1", "--no-render",
                 "--noise", "wrong=0.1,sticky=0.5,miss=0.5,false=1", "--detector", "oracle", "--max-steps", "30",
                 "--workers", "1", "--no-progress", "--out", str(out)]) == 2  # pointing keys need the pointing detector
    assert main(["eval", "--tasks", "cup-pick-place", "--methods", "bklva,random", "--seeds", "1", "--no-render",
                 "--noise", "wrong=0.1,sticky=0.5", "--max-steps", "30", "--workers", "1", "--no-progress",
                 "--out", str(out)]) == 0
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert {r["method"] for r in rows} == {"bklva", "random"}
    assert all(r["noise_wrong"] == 0.1 and r["settings"]["noise"] == "wrong=0.1,sticky=0.5" for r in rows)
    head = json.loads((out / "episodes" / rows[0]["key"] / "episode.jsonl").read_text().splitlines()[0])
    assert head["noise"]["wrong"] == 0.1
    # A specification that names no wrong-answer rate: --noise-wrong sweeps it, one cell per rate.
    swept = tmp_path / "swept"
    assert main(["eval", "--tasks", "cup-pick-place", "--methods", "bklva", "--seeds", "1", "--no-render",
                 "--noise", "sticky=1", "--noise-wrong", "0,0.2", "--max-steps", "30", "--workers", "1",
                 "--no-progress", "--out", str(swept)]) == 0
    rows = [json.loads(line) for line in (swept / "results.jsonl").read_text().splitlines()]
    assert sorted(r["noise_wrong"] for r in rows) == [0.0, 0.2]


# -- the oracle's error models -------------------------------------------------------------------


def _frame(name: str, k: int) -> CameraFrame:
    """A frame whose pixels spell ``k``: a distinct image for each ``k``."""
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb.reshape(-1)[:4] = np.frombuffer(int(k).to_bytes(4, "big"), np.uint8)
    return CameraFrame(name, rgb, np.zeros((4, 4), np.float32), np.eye(3), np.eye(4))


def _oracle(noise: NoiseModel, truth: dict) -> OraclePerceiver:
    p = OraclePerceiver(noise)
    ch = OracleChannel()
    seg = np.ones((4, 4), np.int32)
    ch.update(OracleView((Masks("body", seg, ("", "cup1")),), truth, {}))
    p.connect(ch)
    return p


def test_the_independent_flip_keeps_its_draws():
    """Without an error model the oracle draws exactly as before (the recorded episodes stay as they were)."""
    obs = Observation((_frame("body", 1),), frozenset(), CUP)
    p = _oracle(NoiseModel(0.3, 0.1, seed=5), {CUP: True})
    rng = np.random.default_rng(5)
    for _ in range(200):
        (a,) = p.evaluate(obs, [CUP])
        if rng.random() < 0.1:
            assert a.value is None
        elif rng.random() < 0.3:
            assert a.value is False
        else:
            assert a.value is True
        assert a.view == obs.cameras[0].view and a.p_true is None


def test_sticky_errors_repeat_on_the_same_image_and_keep_the_rate():
    noise = NoiseModel(0.2, seed=1, sticky=1.0)
    p = _oracle(noise, {CUP: True})
    frames = [_frame("body", i) for i in range(400)]
    first = [p.evaluate(Observation((f,), frozenset(), CUP), [CUP])[0].value for f in frames]
    again = [p.evaluate(Observation((f,), frozenset(), CUP), [CUP])[0].value for f in frames]
    assert first == again  # the same image, the same answer
    assert 0.13 < first.count(False) / len(first) < 0.27  # each answer still wrong at the rate given
    # Half sticky: the independent flip beside them keeps the overall rate.
    half = _oracle(NoiseModel(0.2, seed=1, sticky=0.5), {CUP: True})
    values = [half.evaluate(Observation((f,), frozenset(), CUP), [CUP])[0].value for f in frames for _ in range(2)]
    assert 0.15 < values.count(False) / len(values) < 0.25
    assert NoiseModel(0.2, sticky=0.5).flip == pytest.approx((0.2 - 0.1) / 0.9)


def test_a_biased_object_is_misjudged_from_every_view():
    truth = {Atom("containerempty", (f"cup{i}",)): True for i in range(200)}
    p = _oracle(NoiseModel(0.0, seed=2, bias=0.3), truth)
    obs = [Observation((_frame("body", i),), frozenset(), None) for i in range(3)]
    verdicts = [[a.value for a in p.evaluate(o, list(truth))] for o in obs]
    assert verdicts[0] == verdicts[1] == verdicts[2]
    assert 0.2 < verdicts[0].count(False) / len(truth) < 0.4
    wrong = next(a for a in p.evaluate(obs[0], list(truth)) if a.value is False)
    assert "every view" in wrong.explanation


def test_confidence_correlated_errors_state_their_confidence():
    p = _oracle(NoiseModel(0.5, seed=3, confident=0.25), {CUP: True})
    answers = [p.evaluate(Observation((_frame("body", i),), frozenset(), CUP), [CUP])[0] for i in range(400)]
    assert all(a.p_true == CONFIDENT for a in answers if a.value)  # right answers: confident
    wrong = [a for a in answers if a.value is False]
    confident = sum(1 for a in wrong if a.p_true == pytest.approx(1 - CONFIDENT))
    assert all(a.p_true in (pytest.approx(1 - CONFIDENT), pytest.approx(1 - HEDGED)) for a in wrong)
    assert 0.15 < confident / len(wrong) < 0.35


def test_a_rate_out_of_range_is_a_bklva_error():
    with pytest.raises(BklvaError, match="noise sticky must be a probability"):
        NoiseModel(0.1, sticky=1.5)


# -- the views -----------------------------------------------------------------------------------


def test_a_view_is_the_camera_its_pose_and_its_pixels():
    a, b = _frame("body", 1), _frame("body", 1)
    assert a.view == b.view and a.view != _frame("hand", 1).view and a.view != _frame("body", 2).view
    moved = CameraFrame("body", a.rgb, a.depth, a.intrinsics, np.diag([1.0, 1.0, 1.0, 1.0]) + np.eye(4) * 0.01)
    assert moved.view != a.view
    negative_zero = CameraFrame("body", a.rgb, a.depth, a.intrinsics, np.eye(4) * np.where(np.eye(4), 1.0, -0.0))
    assert negative_zero.view == a.view
    assert views_of(()) is None and views_of((a,)) == a.view and views_of((a, b)) != a.view


# -- fusion per view -----------------------------------------------------------------------------


def test_per_view_fusion_is_the_independent_sum_at_no_stickiness_and_nothing_new_at_full():
    q = 0.1
    for k in range(5):
        assert view_log_odds(k, 0, q, 0.0) == pytest.approx(k * logit(0.9))
        assert view_log_odds(k + 1, 0, q, 1.0) == pytest.approx(logit(0.9))  # the same image: one answer's worth
    assert view_log_odds(1, 1, q, 1.0) == 0.0  # impossible under the model: no evidence
    # Partly sticky: a second answer from one image is worth something, less than a second view.
    one, two = view_log_odds(1, 0, q, 0.1), view_log_odds(2, 0, q, 0.1)
    assert one == pytest.approx(logit(0.9)) and one < two < 2 * one
    assert probability(two) > 0.95  # two agreeing looks at 10% wrong, 10% of them sticky: still knowledge at 0.95


@given(st.integers(0, 6), st.integers(0, 6), st.floats(0.01, 0.45), st.floats(0.0, 1.0))
def test_per_view_fusion_is_finite_and_antisymmetric(nt, nf, q, s):
    v = view_log_odds(nt, nf, q, s)
    assert math.isfinite(v) and v == pytest.approx(-view_log_odds(nf, nt, q, s), abs=1e-9)


def test_fuse_view_adds_up_to_the_view_log_odds():
    rec, total = None, 0.0
    for value in (True, True, False, True):
        rec, w = fuse_view(rec, value, 0.0, False, 0.1, 0.3)
        total += w
    assert total == pytest.approx(view_log_odds(3, 1, 0.1, 0.3))
    # An answer with a probability of its own: full weight the first time, (1 - s) after.
    rec, w1 = fuse_view(None, True, 2.0, True, 0.1, 0.25)
    rec, w2 = fuse_view(rec, True, 2.0, True, 0.1, 0.25)
    assert (w1, w2) == (2.0, pytest.approx(1.5))


def test_the_belief_fuses_per_view_where_stickiness_is_assumed():
    same = [Answer(CUP, True, view="v1"), Answer(CUP, True, view="v1")]
    two = [Answer(CUP, True, view="v1"), Answer(CUP, True, view="v2")]
    sure = dict(assumed_wrong=0.1, confidence=0.95)
    assert fuse_answers({}, same, **sure).log_odds[CUP] == pytest.approx(2 * logit(0.9))  # independent, as before
    f = fuse_answers({}, same, sticky=1.0, **sure)
    assert f.log_odds[CUP] == pytest.approx(logit(0.9)) and f.repeated == {CUP}
    assert fuse_answers({}, two, sticky=1.0, **sure).log_odds[CUP] == pytest.approx(2 * logit(0.9))
    # The views persist in the belief between observations.
    later = fuse_answers(f.log_odds, [Answer(CUP, True, view="v1")], sticky=1.0, views=f.views, **sure)
    assert later.log_odds[CUP] == pytest.approx(logit(0.9))
    # No view (nothing rendered): an independent look, whatever is assumed.
    assert fuse_answers({}, [Answer(CUP, True), Answer(CUP, True)], sticky=1.0, **sure).log_odds[CUP] == \
        pytest.approx(2 * logit(0.9))


def test_a_look_that_repeats_an_image_is_spent_until_the_view_changes():
    belief = RobotBelief()
    assoc = Association((), {}, (), ())
    kw = dict(assumed_wrong=0.1, confidence=0.95, sticky=1.0)
    b1, _, _ = update_beliefs(belief, assoc, frozenset(), [Answer(CUP, True, view="v")], sensed=CUP, view="v", **kw)
    assert not b1.spent
    b2, _, notes = update_beliefs(b1, assoc, frozenset(), [Answer(CUP, True, view="v")], sensed=CUP, view="v", **kw)
    assert b2.spent == {CUP: "v"} and any("no new evidence" in n for n in notes)
    b3, _, _ = update_beliefs(b2, assoc, frozenset(), [], view="w", **kw)
    assert not b3.spent  # the views changed: looking again may show something new


# -- pointing and the baselines' object list -----------------------------------------------------


def test_the_scripted_server_misses_a_biased_object_in_every_image():
    cfg = ScriptedPointing.parse("bias=0.5,seed=4")
    assert cfg.bias == 0.5
    with pytest.raises(BklvaError, match="bias must be a probability"):
        ScriptedPointing.parse("bias=1.5")
    names = tuple(f"cup{i}" for i in range(40))
    seg = np.repeat(np.arange(1, 41, dtype=np.int32), 2)[None, :].repeat(40, 0)
    with ScriptedPointingServer(cfg) as srv:
        counts = []
        for k in range(2):
            rgb = np.full((40, 80, 3), k, np.uint8)
            frame = CameraFrame("body", rgb, np.zeros((40, 80), np.float32), np.eye(3), np.eye(4))
            srv.register(frame, {n: "cup" for n in names}, Masks("body", seg, ("",) + names))
            reply = srv.answer([{"role": "user", "content": [
                {"type": "text", "text": "Point to every cup in the image."},
                {"type": "image_url", "image_url": {"url": image_data_url(rgb)}}]}])
            counts.append(reply.count(" x"))
        assert counts[0] == counts[1] and 10 < counts[0] < 30  # the same objects missed in both images


def test_the_baselines_object_list_errs_the_same_way_every_run():
    objects = {f"cup{i}": ("cup", "a cup") for i in range(100)}
    noise = ObjectListNoise(miss=0.2, false=2, bias=0.1, seed=7)
    a, b = noise.apply(objects, 3), noise.apply(objects, 3)
    assert a == b and sum(1 for n in a if n.startswith("phantom")) == 2
    kept = [n for n in a if not n.startswith("phantom")]
    assert 60 < len(kept) < 85
    biased = {n for n in objects if n not in noise.apply(objects, 4) and n not in noise.apply(objects, 5)
              and n not in a}
    assert biased  # left out at every step


def test_an_agent_that_can_only_repeat_an_image_ends_stuck_and_says_why():
    """Fully sticky wrong answers, which the oracle tells the agent: a second look at a cup's content from
    where the robot stands shows the same image, is worth nothing, and is not planned again; the
    simulated scene offers no other view of it, so the episode ends stuck with that reason, well
    before the step limit."""
    r = run_task("empty-cup-removal", seed=3, noise=NoiseModel(0.2, seed=3, sticky=1.0), compute_optimal=False)
    assert not r.success and "would only repeat images already used" in r.reason, r.reason
    assert r.executed < 60
    notes = [c for s in r.episode.steps for c in s.contradictions]
    assert any("no new evidence from here" in n for n in notes)


# -- the assumed existence rates and stickiness on the command line ------------------------------


@pytest.mark.parametrize("argv, flag", [
    (["run", "cup-pick-place", "--existence", "prior=1.5"], "--existence prior"),
    (["run", "cup-pick-place", "--existence", "miss=1"], "--existence miss"),
    (["run", "cup-pick-place", "--existence", "prior=0"], "--existence prior"),
    (["run", "cup-pick-place", "--existence", "wobble=0.1"], "--existence"),
    (["run", "cup-pick-place", "--existence", "false=x"], "--existence"),
    (["run", "cup-pick-place", "--existence", "false=0.1,false=0.2"], "--existence"),
    (["run", "cup-pick-place", "--assume-sticky", "1.5"], "--assume-sticky"),
    (["eval", "--tasks", "cup-pick-place", "--seeds", "1", "--existence", "false=1"], "--existence false"),
    (["eval", "--tasks", "cup-pick-place", "--seeds", "1", "--assume-sticky", "-0.1"], "--assume-sticky"),
])
def test_run_and_eval_refuse_bad_existence_rates_and_stickiness_with_one_line(tmp_path, capsys, argv, flag):
    assert main([*argv, *(["--out", str(tmp_path / "ev"), "--no-progress"] if argv[0] == "eval" else [])]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and flag in err and "Traceback" not in err, err
    assert not (tmp_path / "ev").exists()


def test_the_assumed_existence_rates_and_stickiness_reach_the_agent(tmp_path):
    from bklva.belief.objects import ExistenceModel, parse_existence

    assert parse_existence("prior=0.5, miss=0.3") == ExistenceModel(prior=0.5, miss=0.3, false=0.1)
    run = tmp_path / "run"
    assert main(["run", "cup-pick-place", "--noise", "false=1", "--existence", "prior=0.5,miss=0.3",
                 "--assume-sticky", "0.5", "--max-steps", "2", "--quiet", "--out", str(run)]) in (0, 1)
    lines = [json.loads(line) for line in (run / "episode.jsonl").read_text().splitlines()]
    assert lines[0]["existence"] == {"prior": 0.5, "miss": 0.3, "false": 0.1} and lines[0]["assume_sticky"] == 0.5
    m = ExistenceModel(prior=0.5, miss=0.3)
    # Founded at the stated prior, one hit more for each camera after the first that saw it at once.
    founded = {round(probability(m.founding(views=k)), 4) for k in (1, 2)}
    assert lines[1]["objects"] and all(o["existence"] in founded for o in lines[1]["objects"])
    out = tmp_path / "ev"
    assert main(["eval", "--tasks", "cup-pick-place", "--methods", "bklva", "--seeds", "1", "--max-steps", "2",
                 "--noise", "false=1", "--existence", "prior=0.5", "--assume-sticky", "0.5", "--workers", "1",
                 "--no-progress", "--out", str(out)]) == 0
    row = json.loads((out / "results.jsonl").read_text().splitlines()[0])
    assert row["settings"]["existence"] == "prior=0.5" and row["settings"]["assume_sticky"] == 0.5
