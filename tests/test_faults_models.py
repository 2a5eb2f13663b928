"""Model-server faults for every command that calls a model, against a fake
OpenAI-compatible server on 127.0.0.1 (tests/fake_openai.py) that answers HTTP 500,
429 with Retry-After, 401, a body that is not JSON, no choices, prose, or hangs, or
drops the connection. Each case checks the exit status, one clear line (or the episode's
'stuck: model error' with the call counts), no traceback, that the timeout bounds the
wait, and that nothing is written outside the command's output folder."""

from __future__ import annotations

import re
import time

import pytest

pytest.importorskip("openai", reason="the 'openai' package is not installed (pip install 'bklva[llm]')")

from fake_openai import FakeOpenAI
from fault_harness import Sandbox

FAILING = ("500", "429", "401", "bad-json", "empty-choices", "hang", "drop")
TIMEOUT = 1.0  # --model-timeout of every case: a hanging server costs this per request


@pytest.fixture
def box(tmp_path, capsys, monkeypatch):
    return Sandbox(tmp_path, capsys, monkeypatch)


def _model_args(server):
    return ("--model", "fake", "--base-url", server.base_url, "--model-timeout", TIMEOUT)


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_run_with_a_vlm_perceiver(box, mode):
    with FakeOpenAI(mode, hang_seconds=30) as server:
        t0 = time.monotonic()
        r = box.run("run", "cup-pick-place", "--perceiver", "vlm", *_model_args(server), "--samples", 1,
                    "--no-images", "--quiet")
        took = time.monotonic() - t0
    assert r.code == 1, r.err
    lines = r.out.strip().splitlines()
    assert lines[0].startswith("FAILURE: ")
    if mode == "prose":
        # The model answered, in words bklva cannot read: unknown answers, not an error.
        assert "model error" not in lines[0] and lines[1].startswith("model calls ") and " 0 answered" not in lines[1]
    else:
        assert lines[0].startswith("FAILURE: stuck: model error: "), lines[0]
        m = re.match(r"model calls 0 answered, (\d+) failed", lines[1])
        assert m, lines[1]
        # Each failed request is bounded by the timeout, retries and waits included.
        assert took < int(m.group(1)) * (TIMEOUT + 0.5) + 10, (took, lines[1])


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_goal_from_words(box, mode):
    with FakeOpenAI(mode, hang_seconds=30) as server:
        t0 = time.monotonic()
        if mode == "prose":
            r = box.run("goal", "put the cups in the box", "--task", "cup-pick-place", *_model_args(server),
                        "--attempts", 2)
            assert r.code == 1 and r.out == ""
            assert r.message_lines == [r.message_lines[0]]
            assert r.message_lines[0].startswith("bklva: no valid goal: no valid goal after 2 attempt(s)")
        else:
            box.expect_error("goal", "put the cups in the box", "--task", "cup-pick-place", *_model_args(server),
                             match=f"{server.base_url}")
        assert time.monotonic() - t0 < 2 * TIMEOUT + 8


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_run_with_a_goal_in_words(box, mode):
    with FakeOpenAI(mode, hang_seconds=30) as server:
        match = "no valid goal from --goal-text" if mode == "prose" else server.base_url
        box.expect_error("run", "cup-pick-place", "--goal-text", "put the cups in the box", *_model_args(server),
                         "--no-render", "--quiet", match=match)


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_eval_of_a_model_baseline(box, mode):
    with FakeOpenAI(mode, hang_seconds=30) as server:
        args = ("eval", "--tasks", "cup-pick-place", "--methods", "vlm-e2e", "--seeds", 1, *_model_args(server),
                "--no-images", "--no-render", "--no-progress", "--out", "ev")
        if mode == "prose":
            # Answered, unreadable as a plan: an honest failed episode, and a table.
            r = box.run(*args, allowed=("ev",))
            assert r.code == 0 and "| VLM End-to-End | 0% |" in r.out
        else:
            r = box.expect_error(*args, match="every model call failed", allowed=("ev",))
            assert (box.root / "ev" / "results.jsonl").is_file()  # recorded, all the same
            assert server.base_url in r.message_lines[0]
