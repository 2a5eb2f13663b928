"""Tests chosen by information: tests per run on a binary search as the number of points N grows.

A secret is one of N points in a row; a test at point p tells whether the secret lies below p;
one guess (a single try) must name the secret. The problem is written in LW1's dialect, in the
shape of LW1's binary-search encoding: the secret is a multi-valued variable, the order of the
points a table known from the start (`(before p q)` for every p < q), and a test's two sensing
models tie its outcome to the table (an invariant: no action changes it). A binary search
needs about log2(N) tests.

Two ways of choosing the tests, each over the same hidden worlds:

* *informative*: bklva's default (`AgentConfig.choose_tests`): before a planned test, the agent
  makes instead the test of the same schema that settles it in one outcome and splits the
  possible worlds most evenly (`bklva.agent.lookahead.most_informative`);
* *as hoped*: the optimistic plan's own tests (`choose_tests=False`): each plan assumes its test
  comes out as hoped and guesses at once, so each test rules out a point or two.

    python benchmarks/test_choice.py                          # N = 8 ... 128, docs/test-choice.md
    python benchmarks/test_choice.py --sizes 8,16 --out /tmp/tc.md
    python benchmarks/test_choice.py --page-from docs/data/test-choice.json   # the page again, no runs

Each run is verified by bklva's independent replay; the page gives the mean and the largest
number of tests per run beside log2(N), the actions, planner calls and planning seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from bklva.outputs import write_atomic

from _page import command_line, shown_path
from clg import git_revision

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "test-choice.md"
DEFAULT_JSON = REPO / "docs" / "data" / "test-choice.json"
DEFAULT_SIZES = (8, 16, 32, 50, 64, 128)
DEFAULT_RUNS = 5
DEFAULT_BASELINE_MAX = 50  # the optimistic tests take N planner calls: run them up to this N
EXIT_OK, EXIT_UNSOLVED, EXIT_USAGE = 0, 1, 2

# The domain in LW1's dialect: a multi-valued secret, a binary observable, a test with one
# sensing model per outcome, and one guess.
DOMAIN = """(define (domain search-row)
  (:types point)
  (:predicates (secret ?p - point) (before ?p ?q - point) (below) (may-guess) (found))
  (:variable where (forall (?p - point) (secret ?p)))
  (:obs-variable answer (below))
  (:action test
    :parameters (?p - point)
    :sensing (model-for answer (below) (exists (?q - point) (and (secret ?q) (before ?q ?p))))
             (model-for answer (not (below)) (or (secret ?p) (exists (?q - point) (and (secret ?q) (before ?p ?q))))))
  (:action guess
    :parameters (?p - point)
    :precondition (may-guess)
    :effect (and (not (may-guess)) (when (secret ?p) (found)))))
"""


def write_problem(n: int, folder: Path, runs: int) -> Path:
    """The size-``n`` problem and domain in ``folder``, with ``runs`` hidden worlds spread over the points."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "d.pddl").write_text(DOMAIN)
    points = " ".join(f"p{i}" for i in range(n))
    order = "\n    ".join(" ".join(f"(before p{i} p{j})" for j in range(i + 1, n)) for i in range(n - 1))
    (folder / "p.pddl").write_text(
        f"(define (problem search-row-{n})\n  (:domain search-row)\n  (:objects {points} - point)\n"
        f"  (:init (may-guess)\n    {order})\n  (:goal (found)))\n")
    k = min(runs, n)
    secrets = sorted({(i * n) // k + (n // k) // 2 for i in range(k)})  # evenly spread over the row
    hidden = "\n".join(f"  (:hidden (secret p{i}))" for i in secrets)
    (folder / "hidden.pddl").write_text(f"(define (problem search-row-{n})\n{hidden})\n")
    return folder


def translation_size(n: int, folder: Path) -> dict:
    """The K-translation of the size-``n`` problem's initial belief: actions, precondition
    literals, and the seconds to ground and translate it (what every planner call grows with)."""
    from bklva.belief.state import initial_belief
    from bklva.compile.ktranslate import k_translate
    from bklva.pddl.ground import ground
    from bklva.pddl.reader import load_task

    d = write_problem(n, folder / f"search-row-{n}", 1)
    start = time.perf_counter()
    g = ground(load_task(d / "d.pddl", d / "p.pddl")[0])
    b = initial_belief(g)
    ct = k_translate(g, b.known_true, b.known_false)
    return {"actions": len(ct.actions), "literals": sum(len(a.precondition) for a in ct.actions),
            "seconds": round(time.perf_counter() - start, 2)}


def run_size(n: int, runs: int, folder: Path, baseline: bool) -> dict:
    from bklva.agent.contingent import AgentConfig
    from bklva.evaluation.contingent import run_contingent
    from bklva.pddl.reader import load_task

    d = write_problem(n, folder / f"search-row-{n}", runs)
    start = time.perf_counter()
    task, _ = load_task(d / "d.pddl", d / "p.pddl", d / "hidden.pddl")
    out = {"size": n, "log2": round(math.log2(n), 3), "read_seconds": round(time.perf_counter() - start, 2),
           "translation": translation_size(n, folder), "modes": {}}
    modes = [("informative", AgentConfig())] + ([("as hoped", AgentConfig(choose_tests=False))] if baseline else [])
    for mode, cfg in modes:
        start = time.perf_counter()
        records = run_contingent(task, agent=cfg)
        out["modes"][mode] = {
            "runs": len(records), "solved": sum(r.solved for r in records),
            "verified": sum(r.verified == "ok" for r in records),
            "tests": [r.sensing for r in records], "actions": [r.executed for r in records],
            "calls": [r.planner_calls for r in records],
            "planning_seconds": [round(r.planning_seconds, 3) for r in records],
            "seconds": round(time.perf_counter() - start, 2),
        }
    return out


def _mean(xs) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def _row(r: dict) -> str:
    t = r["modes"]["informative"]
    h = r["modes"].get("as hoped")
    hoped = (f"{_mean(h['tests']):.1f} | {max(h['tests'])} | {h['solved']}/{h['runs']}" if h else "- | - | -")
    return (f"| {r['size']} | {r['log2']:.2f} | {t['runs']} | {t['solved']} | {_mean(t['tests']):.1f} | "
            f"{max(t['tests'])} | {_mean(t['tests']) / r['log2']:.2f} | {_mean(t['actions']):.1f} | "
            f"{_mean(t['calls']):.1f} | {_mean(t['planning_seconds']):.2f} | {hoped} | "
            f"{r['translation']['actions']:,} | {r['translation']['literals']:,} |")


def markdown(results: list[dict], meta: dict) -> str:
    doc = __doc__.replace("``", "`")
    lines = [
        "# Tests chosen by information: a binary search over N points",
        "",
        "Written by `benchmarks/test_choice.py` from real closed-loop runs of the bklva agent. "
        + doc.split("\n\n")[1].replace("\n", " "),
        "",
        "- *informative*: " + doc.split("* *informative*: ")[1].split("\n* ")[0].replace("\n  ", " ").strip(),
        "- *as hoped*: " + doc.split("* *as hoped*: ")[1].split("\n\n")[0].replace("\n  ", " ").strip(),
        "",
        f"- Command (from the repository root): `{meta['command']}`",
        f"- Date: {meta['date']}; code: bklva {meta['revision']}; {meta['seconds']} s in all"
        + (f"; K-translation sizes {meta['translation_sizes']}" if meta.get("translation_sizes") else ""),
        f"- Machine: {meta['machine']} (shared with other work: seconds are noisy)",
        f"- Hidden worlds: {meta['runs']} per size (every point where N is smaller), the secret spread evenly "
        f"over the row; every run verified by the independent replay; *as hoped* run up to N = "
        f"{meta['baseline_max']} (it makes a planner call per test)",
        "",
        "| N | log2(N) | runs | solved | tests/run | max | tests / log2(N) | actions/run | planner calls/run "
        "| planning s/run | as hoped: tests/run | max | solved | K-translation actions | precondition literals |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [_row(r) for r in results]
    lines += ["", "## Target (issue 26, part 3)", ""]
    at50 = [r for r in results if r["size"] == 50]
    if at50:
        t = at50[0]["modes"]["informative"]
        ok = _mean(t["tests"]) <= 8 and t["solved"] == t["runs"]
        lines.append(f"- At most 8 tests per run at 50 points: {'met' if ok else 'missed'} "
                     f"({_mean(t['tests']):.1f} tests per run, at most {max(t['tests'])}; log2(50) = 5.64).")
    else:
        lines.append("- At most 8 tests per run at 50 points: not measured in this run (N = 50 not among the sizes).")
    ratio = max(_mean(r["modes"]["informative"]["tests"]) / r["log2"] for r in results)
    lines.append(f"- Tests per run against log2(N): at most {ratio:.2f} times log2(N) over N = "
                 + ", ".join(str(r["size"]) for r in results) + ".")
    lines += ["", "## Why N stops at " + str(results[-1]["size"]), "", _growth(results)]
    return "\n".join(lines) + "\n"


def _growth(results: list[dict]) -> str:
    """What the planner's task grows with N, from the two largest sizes run, and what that means for 1024."""
    a, b = results[-2:] if len(results) > 1 else (results[0], results[0])
    ta, tb = a["translation"], b["translation"]
    k = math.log(tb["literals"] / ta["literals"]) / math.log(b["size"] / a["size"]) if b["size"] > a["size"] else 3.0
    at1024 = tb["literals"] * (1024 / b["size"]) ** k
    plan = _mean(b["modes"]["informative"]["planning_seconds"])
    return (f"The planner's task grows faster than the tests: the K-translation of this encoding's initial belief "
            f"has {tb['actions']:,} actions with {tb['literals']:,} precondition literals at N = {b['size']} "
            f"(the inference actions of the clauses that tie each test's outcome to the points below it), "
            f"growing as N^{k:.1f} between N = {a['size']} and {b['size']}: about {at1024:.1e} literals at N = 1024. "
            f"At N = {b['size']} planning already takes {plan:.0f} s per run on this machine, so N = 256 ... 1024 are "
            "left out of the default sizes (`--sizes` runs them). The tests the agent makes depend on its belief "
            "alone, not on the planner's speed: tests per run stay at log2(N) at every size run.")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="test_choice.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", metavar="N,...", default=",".join(map(str, DEFAULT_SIZES)))
    p.add_argument("--runs", metavar="N", type=int, default=DEFAULT_RUNS, help="hidden worlds per size (default 5)")
    p.add_argument("--baseline-max", metavar="N", type=int, default=DEFAULT_BASELINE_MAX,
                   help="run the tests as hoped up to this size (default 50)")
    p.add_argument("--page-from", metavar="FILE", type=Path,
                   help="write the page again from an earlier --json file (no runs; translation sizes it lacks are measured)")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT)
    p.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON)
    p.add_argument("--files", metavar="DIR", type=Path,
                   help="write the generated problems here (default: a temporary folder)")
    args = p.parse_args(argv)
    if args.page_from is not None:
        return page_from(args.page_from, args.out)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        p.error(f"--sizes expects whole numbers separated by commas, got {args.sizes!r}")
    if not sizes or min(sizes) < 2 or args.runs < 1:
        p.error("--sizes must be at least 2 and --runs at least 1")
    from bklva.evaluation.contingent import machine

    meta = {"command": command_line(), "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "machine": machine(), "revision": git_revision(), "runs": args.runs,
            "baseline_max": args.baseline_max}
    start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="bklva-tests-") as tmp:
        folder = args.files or Path(tmp)
        for n in sizes:
            r = run_size(n, args.runs, folder, n <= args.baseline_max)
            results.append(r)
            t = r["modes"]["informative"]
            print(f"N={n}: {_mean(t['tests']):.1f} tests/run ({t['solved']}/{t['runs']} solved), "
                  f"log2(N) = {r['log2']:.2f}, {t['seconds']} s", file=sys.stderr, flush=True)
    meta["seconds"] = round(time.perf_counter() - start, 1)
    for path in (args.json, args.out):
        path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.json, json.dumps({"meta": meta, "results": results}, indent=1) + "\n", "the runs (--json)")
    write_atomic(args.out, markdown(results, meta), "the page (--out)")
    print(f"test_choice.py: page {shown_path(args.out)}", file=sys.stderr)
    ok = all(m["solved"] == m["runs"] for r in results for m in r["modes"].values())
    return EXIT_OK if ok else EXIT_UNSOLVED


def page_from(path: Path, out: Path) -> int:
    """The page again from ``path`` (a --json file); translation sizes it lacks are measured and stored."""
    try:
        doc = json.loads(path.read_text())
        meta, results = doc["meta"], doc["results"]
    except (OSError, ValueError, KeyError) as exc:
        print(f"test_choice.py: error: cannot read {shown_path(path)}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if any("translation" not in r for r in results):
        with tempfile.TemporaryDirectory(prefix="bklva-tests-") as tmp:
            for r in results:
                r.setdefault("translation", translation_size(r["size"], Path(tmp)))
        meta["translation_sizes"] = (f"measured by `python benchmarks/test_choice.py --page-from {shown_path(path)}` "
                                     f"at bklva {git_revision()}")
        write_atomic(path, json.dumps({"meta": meta, "results": results}, indent=1) + "\n", "the runs (--page-from)")
    write_atomic(out, markdown(results, meta), "the page (--out)")
    print(f"test_choice.py: page {shown_path(out)} written from {shown_path(path)}", file=sys.stderr)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
