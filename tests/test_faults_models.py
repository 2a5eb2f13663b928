"""Model-server faults for every command that calls a model, against a fake
OpenAI-compatible server on 127.0.0.1 (tests/fake_openai.py) that answers HTTP 500,
429 with Retry-After, 401, a body that is not JSON, no choices, prose, or hangs, or
drops the connection. Each case checks the exit status, one clear line (or the episode's
'stuck: model error' with the call counts), no traceback, that the timeout bounds the
wait, and that nothing is written outside the command's output folder."""

from __future__ import annotations

import json
import re
import threading
import time

import pytest

pytest.importorskip("openai", reason="the 'openai' package is not installed (pip install 'bklva[llm]')")

from fake_openai import MALFORMED, FakeOpenAI
from fault_harness import Sandbox

from bklva.errors import ModelError
from bklva.models.client import OpenAIChat
from bklva.models.types import ModelConfig

FAILING = ("500", "429", "401", "bad-json", "empty-choices", "hang", "drop", "trickle",
           "body:choices-not-a-list", "body:usage-strings", "body:usage-infinity", "body:deep")
TIMEOUT = 1.0  # --model-timeout of every case: a hanging server costs this per request
# A hanging or trickling server holds a request this long (a trickle sends one byte every half
# second: minutes per reply); the limits below only catch a request the timeout did not bound,
# however slow the machine (they are not a measure of speed).
HANG = 600.0
SLACK = 90.0


def serve(mode: str) -> FakeOpenAI:
    """The fake server for ``mode``; ``body:NAME`` answers 200 with ``fake_openai.MALFORMED[NAME]``."""
    if mode.startswith("body:"):
        return FakeOpenAI("body", body=MALFORMED[mode.removeprefix("body:")])
    return FakeOpenAI(mode, hang_seconds=HANG)


@pytest.fixture
def box(tmp_path, capsys, monkeypatch):
    return Sandbox(tmp_path, capsys, monkeypatch)


def _model_args(server):
    return ("--model", "fake", "--base-url", server.base_url, "--model-timeout", TIMEOUT)


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_run_with_a_vlm_perceiver(box, mode):
    with serve(mode) as server:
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
        assert took < int(m.group(1)) * (TIMEOUT + 1) + SLACK, (took, lines[1])


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_goal_from_words(box, mode):
    with serve(mode) as server:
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
        assert time.monotonic() - t0 < 2 * TIMEOUT + SLACK


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_run_with_a_goal_in_words(box, mode):
    with serve(mode) as server:
        match = "no valid goal from --goal-text" if mode == "prose" else server.base_url
        box.expect_error("run", "cup-pick-place", "--goal-text", "put the cups in the box", *_model_args(server),
                         "--no-render", "--quiet", match=match)


@pytest.mark.parametrize("mode", FAILING + ("prose",))
def test_eval_of_a_model_baseline(box, mode):
    with serve(mode) as server:
        args = ("eval", "--tasks", "cup-pick-place", "--methods", "vlm-e2e", "--seeds", 1, *_model_args(server),
                "--no-images", "--no-render", "--no-progress", "--out", "ev")
        if mode == "prose":
            # Answered, unreadable as a plan: an honest failed episode, and a table.
            r = box.run(*args, allowed=("ev",))
            assert r.code == 0 and "| VLM End-to-End | 0% |" in r.out
            summary = json.loads((box.root / "ev" / "summary.json").read_text())
            (group,) = summary["groups"]
            steps = json.loads((box.root / "ev" / "results.jsonl").read_text().splitlines()[0])["executed"]
            want = round(server.requests / steps, 3) if steps else None
            assert group["model_requests_per_step"] == summary["model_calls"]["requests_per_step"] == want
        else:
            r = box.expect_error(*args, match="every model call failed", allowed=("ev",))
            assert (box.root / "ev" / "results.jsonl").is_file()  # recorded, all the same
            assert server.base_url in r.message_lines[0]


# -- credentials ----------------------------------------------------------------------------

SECRET = "sk-bklva-LEAK-4b1d9e77"  # in the URL
KEY = "sk-bklva-KEY-90c2aa13"  # the API key, which the echoing server sends back in its reply


def _files_holding(root, secrets):
    found = []
    for p in root.rglob("*"):
        if p.is_file():
            data = p.read_bytes()
            found += [f"{p.relative_to(root)} holds {s}" for s in secrets if s.encode() in data]
    return found


@pytest.mark.parametrize("where", ["userinfo", "query", "env"])
def test_no_credential_is_stored_or_printed(box, monkeypatch, where):
    """A key in the URL's user-info, in its query or in $OPENAI_BASE_URL, and the API key a server
    echoes, reach no file (model cache, results.jsonl/json, summary.json, episode.jsonl) and no line."""
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    printed = []
    with FakeOpenAI("echo-key") as server, FakeOpenAI("500") as failing:
        def url(s):
            return {"userinfo": s.base_url.replace("http://", f"http://bklva:{SECRET}@"),
                    "query": s.base_url + f"?api-key={SECRET}", "env": s.base_url + f"?key={SECRET}"}[where]

        def base(s):
            if where == "env":
                monkeypatch.setenv("OPENAI_BASE_URL", url(s))
                return ()
            return ("--base-url", url(s))

        common = ("--model", "fake", "--model-timeout", 30)
        r = box.run("eval", "--tasks", "cup-pick-place", "--methods", "vlm-e2e", "--seeds", 1, *common, *base(server),
                    "--no-images", "--no-render", "--no-progress", "--out", "ev", allowed=("ev",))
        printed += [r.out, r.err]
        assert r.code == 0, r.err
        r = box.run("run", "cup-pick-place", "--perceiver", "vlm", *common, *base(server), "--samples", 1,
                    "--no-images", "--quiet", "--out", "ep", allowed=("ep",))
        printed += [r.out, r.err]
        assert server.keys and all(SECRET in k or KEY in k or k.startswith("Basic ") for k in server.keys)
        r = box.expect_error("goal", "put the cups in the box", "--task", "cup-pick-place", *common, *base(failing),
                             match="HTTP 500")
        printed += [r.out, r.err]
    for name in ("results.jsonl", "results.json", "summary.json"):
        assert (box.root / "ev" / name).is_file(), name
    assert (box.root / "ep" / "episode.jsonl").is_file()
    assert any((box.root / "cache").rglob("*.json"))
    assert "[redacted]" in (box.root / "ev" / "results.jsonl").read_text()
    assert not _files_holding(box.root, (SECRET, KEY))
    assert not [s for s in (SECRET, KEY) if any(s in text for text in printed)]


BAD_URLS = [("unbalanced-bracket", f"http://u:{SECRET}@[::1", "is not an http:// or https:// URL with a host"),
            ("port-out-of-range", f"http://u:{SECRET}@127.0.0.1:99999/v1", "has no valid port"),
            ("not-http", f"ftp://u:{SECRET}@127.0.0.1/v1", "is not an http:// or https:// URL"),
            ("not-a-url", f"not a url {SECRET}", "is not an http:// or https:// URL with a host")]


@pytest.mark.parametrize("case, url, match", BAD_URLS, ids=[c[0] for c in BAD_URLS])
@pytest.mark.parametrize("where", ["option", "env"])
def test_a_server_url_that_is_not_one_is_one_line_without_its_credentials(box, monkeypatch, case, url, match, where):
    if where == "env":
        monkeypatch.setenv("OPENAI_BASE_URL", url)
    r = box.expect_error("goal", "put the cups in the box", "--task", "cup-pick-place", "--model", "fake",
                         *(("--base-url", url) if where == "option" else ()), match=match)
    assert SECRET not in r.err + r.out


# -- the request's worker thread --------------------------------------------------------------


@pytest.mark.parametrize("mode", ["trickle-headers", "trickle"])
def test_a_trickling_server_leaves_no_request_thread_behind(tmp_path, mode):
    """The whole request is bounded by the timeout, and so is the thread that sends it: with the
    server still trickling (a byte a second, for minutes), the worker ends with the request."""
    def workers() -> set:
        return {t for t in threading.enumerate() if t.name == "bklva-model-request"}

    before = workers()
    # A byte a second: each read gets one well inside the 2 s timeout, so only a bound on the
    # whole request ends it; the trickle lasts far longer than the limits below.
    with FakeOpenAI(mode, trickle_seconds=1.0) as server:
        client = OpenAIChat(ModelConfig(model="fake", base_url=server.base_url, timeout=2.0, max_retries=0,
                                        cache_dir=str(tmp_path / "cache")), use_cache=False)
        t0 = time.monotonic()
        with pytest.raises(ModelError, match="within the 2 s timeout"):
            client.chat([{"role": "user", "content": "hello"}])
        assert time.monotonic() - t0 < 2.0 + SLACK
        left = workers() - before
        for t in left:
            t.join(timeout=SLACK)  # a limit only a worker stuck with the server reaches
        assert not [t for t in left if t.is_alive()], "the request's thread still reads from the trickling server"
        client.close()
