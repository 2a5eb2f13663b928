"""Baselines and ``bklva eval``: strict action parsing, metrics on hand-made records, a small
evaluation end to end, resuming after a kill, and the model baselines on scripted replies."""

from __future__ import annotations

import collections
import itertools
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from bklva.baselines.actions import format_action, parse_plan
from bklva.baselines.policies import LabelLLM, RandomPolicy, VLMEndToEnd, run_policy
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.app.runner import EvalConfig, aggregate, run_eval, summary_markdown
from bklva.models.types import Accounting, ChatResult
from bklva.tasks import TASKS

TYPES = {"robot": "robot", "cup1": "cup", "table1": "surface", "bin1": "receptacle"}


@pytest.mark.parametrize("line, error", [
    ("PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[]", None),
    ("pickobjectfromtop(robot:robot, cup1:cup, table1:surface)[]", None),  # names are case-insensitive
    ("1. PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[]", "is not 'skill(obj:type, ...)[params]'"),
    ("PickObjectFromTop(robot:robot, cup1:cup, table1:surface)", "is not 'skill"),
    ("FlyAway(robot:robot)[]", "unknown skill 'FlyAway'"),
    ("PickObjectFromTop(robot:robot, cup9:cup, table1:surface)[]", "unknown object 'cup9'"),
    ("PickObjectFromTop(robot:robot, cup1:cup)[]", "takes 3 objects, got 2"),
    ("PickObjectFromTop(robot:robot, table1:surface, cup1:cup)[]", "table1 is a surface"),
    ("PickObjectFromTop(robot, cup1:cup, table1:surface)[]", "is not 'object:type'"),
    ("PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[0.5]", "no continuous parameters"),
])
def test_strict_parsing_of_one_line(line, error):
    plan = parse_plan(f"Explanation of scene + your reasoning\nok\n\nPlan:\n{line}\n", TYPES)
    if error is None:
        assert plan.actions == ("(pickobjectfromtop robot cup1 table1)",) and plan.error is None
    else:
        assert plan.actions == () and error in plan.error


def test_a_malformed_line_ends_the_plan_there():
    text = ("Plan:\nMoveToHandViewObjectFromTop(robot:robot, cup1:cup)[]\n```\n"
            "ObserveCupContent(robot:robot, cup1:cup, table1:surface)[]")
    plan = parse_plan(text, TYPES)
    assert plan.actions == ("(movetohandviewobjectfromtop robot cup1)",) and "line 2" in plan.error
    assert parse_plan("no plan here", TYPES).error == "the reply has no 'Plan:' line"
    assert format_action("(observecupcontent robot cup1 table1)", TYPES) == \
        "ObserveCupContent(robot:robot, cup1:cup, table1:surface)[]"


def test_metrics_on_hand_made_records():
    rows = [
        {"task": "t", "method": "m", "noise_wrong": 0.0, "seed": 0, "success": True, "spl": 1.0, "reason": "ok"},
        {"task": "t", "method": "m", "noise_wrong": 0.0, "seed": 1, "success": False, "spl": 0.0, "reason": "stuck: x"},
        {"task": "t", "method": "m", "noise_wrong": 0.0, "seed": 2, "success": True, "spl": 0.5, "reason": "ok"},
    ]
    a = aggregate(rows)[("t", "m", 0.0)]
    assert a["success_rate"] == pytest.approx(2 / 3) and a["spl_mean"] == pytest.approx(0.5)
    assert a["spl_std"] == pytest.approx(0.4082, abs=1e-3)
    md = summary_markdown(EvalConfig(tasks=("t",), methods=("m",), seeds=3), rows)
    assert "| m | 67% | 0.50 ± 0.41 |" in md and "- m: stuck: 1" in md


def test_random_is_uniform_over_type_valid_actions_and_fails_honestly():
    from bklva.tasks import robot_domain
    from bklva.tasks.predicates import LOOK_SCHEMAS

    env = RobotEnv("cup-pick-place", config=EnvConfig(render=False))
    policy = RandomPolicy()
    policy.connect(env.oracle_channel())  # a baseline takes the simulator's object list
    obs = env.reset(seed=0)
    policy.reset(obs, seed=0)
    # Every type-valid grounding of every paper operator over the objects in view, built
    # here from the domain (independently of the policy's own enumeration).
    domain = robot_domain()
    types = {"robot": "robot", **{n: t for n, (t, _) in env.oracle_channel().view.objects.items()}}
    valid = set()
    for a in domain.actions:
        if a.name in LOOK_SCHEMAS:
            continue  # bklva's own looks at visual facts are not the paper's operators
        pools = [[n for n in types if domain.is_subtype(types[n], t)] for _, t in a.params]
        valid |= {"(" + " ".join((a.name, *c)) + ")" for c in itertools.product(*pools)}
    n = 200 * len(valid)
    counts = collections.Counter(policy.act() for _ in range(n))
    assert set(counts) == valid  # nothing type-invalid, nothing valid left out
    # Uniform: Pearson's chi-square against equal counts stays below its 0.1% critical
    # value (Wilson-Hilferty approximation); the seed makes the draw, and so the test, fixed.
    k, expected = len(valid), n / len(valid)
    chi2 = sum((c - expected) ** 2 / expected for c in counts.values())
    df = k - 1
    critical = df * (1 - 2 / (9 * df) + 3.09 * (2 / (9 * df)) ** 0.5) ** 3
    assert chi2 < critical, (chi2, critical, k)
    # A policy that prefers one action fails the same check (the check can fail).
    biased = counts + collections.Counter({sorted(valid)[0]: n // k})
    assert sum((biased[a] - expected) ** 2 / expected for a in valid) > critical
    env.close()
    ep = run_policy(RandomPolicy(), RobotEnv("cup-pick-place", config=EnvConfig(render=False)), seed=0, max_steps=50)
    assert not ep.success and ep.steps
    assert ep.reason.startswith("illegal transition") or "step limit" in ep.reason


def test_small_evaluation_end_to_end(tmp_path):
    cfg = EvalConfig(tasks=("cup-pick-place", "drawer-cleaning"), methods=("bklva", "random"), seeds=2,
                     noise_wrong=(0.0, 0.2), workers=2, out=str(tmp_path / "ev"), render=False)
    rows = run_eval(cfg, progress=False)
    assert len(rows) == 2 * 2 * 2 * 2
    out = tmp_path / "ev"
    for name in ("results.jsonl", "results.csv", "results.json", "summary.md", "summary.json", "plots/tasks.png", "plots/noise.png"):
        assert (out / name).exists(), name
    md = (out / "summary.md").read_text()
    assert "| bklva (oracle perceiver) | 100% | 1.00 ± 0.00 | 0 | 100% | 1.00 ± 0.00 | 0 |" in md
    for r in rows:
        assert (out / r["episode_dir"] / "episode.jsonl").exists()
    # A rerun finds everything done and runs nothing.
    recorded = (out / "results.jsonl").read_text()
    assert len(run_eval(cfg, progress=False)) == len(rows)
    assert (out / "results.jsonl").read_text() == recorded  # no episode ran again


def test_resume_after_a_kill(tmp_path):
    out = tmp_path / "ev"
    cmd = [sys.executable, "-m", "bklva.cli", "eval", "--tasks", "sort-weight", "--methods", "bklva", "--seeds", "6",
           "--workers", "1", "--out", str(out), "--no-render", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.time() + 600  # only a hang waits this long
    while time.time() < deadline and proc.poll() is None and (not results.exists() or len(results.read_text().splitlines()) < 2):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = [json.loads(l) for l in results.read_text().splitlines() if l.strip()]
    assert 2 <= len(before) < 6
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after = [json.loads(l) for l in results.read_text().splitlines() if l.strip()]
    assert sorted(x["seed"] for x in after) == list(range(6))  # nothing lost, nothing run twice
    assert [x["key"] for x in after[:len(before)]] == [x["key"] for x in before]


class Scripted:
    def __init__(self, reply):
        self.reply = reply
        self.accounting = Accounting()
        self.prompts = []

    def chat(self, messages, **kw):
        self.prompts.append(messages)
        r = ChatResult(self.reply(len(self.prompts)) if callable(self.reply) else self.reply, False, 100, 20, 0.01)
        self.accounting.add(r)
        return r


def test_vlm_end_to_end_on_scripted_replies():
    spec = TASKS["cup-pick-place"]
    plan = ("Explanation of scene + your reasoning\nTwo cups.\n\nPlan:\n"
            "PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[]\nPlaceObjectInside(robot:robot, cup1:cup, box1:receptacle)[]\n"
            "PickObjectFromTop(robot:robot, cup2:cup, table1:surface)[]\nPlaceObjectInside(robot:robot, cup2:cup, box1:receptacle)[]\n")
    steps = iter([0, 1, 2, 3])

    def reply(n):
        k = next(steps)
        lines = plan.split("Plan:\n")[1].splitlines()[k:]
        return "Plan:\n" + "\n".join(lines)

    vlm = Scripted(reply)
    ep = run_policy(VLMEndToEnd(vlm, spec.goal_text, spec.goal_pddl), RobotEnv("cup-pick-place"), seed=0, max_steps=10)
    assert ep.success and len(ep.steps) == 4
    first = vlm.prompts[0][0]["content"]
    assert "PickObjectFromTop: types=[robot, movable, immovable]" in first[0]["text"]
    assert any(part["type"] == "image_url" for part in first)
    assert "PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[]" in vlm.prompts[1][0]["content"][0]["text"]


def test_unreadable_plan_stops_the_episode_with_its_reason():
    spec = TASKS["cup-pick-place"]
    llm = Scripted("Sure! 1. pick the cups 2. put them in the box")
    vlm = Scripted("1. ok [Yes]")
    ep = run_policy(LabelLLM(vlm, llm, spec.goal_text, spec.goal_pddl), RobotEnv("cup-pick-place"), seed=0, max_steps=5)
    assert not ep.success and ep.reason == "stuck: no usable plan: the reply has no 'Plan:' line"
