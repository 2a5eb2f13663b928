"""One observation that tells which of N hidden causes holds: actions per run as N grows.

A machine has one faulty part among N; a panel shows one of N codes, and a table known
from the start says which part each code stands for. The problem is written in LW1's
dialect (``tests/data/lw1/diagnose/`` is its N = 5 instance): the panel is one
multi-valued observable variable, and reading it is one action whose sensing model ties
each code to its part through the table (an invariant: no action changes it). Reading the
panel once and replacing the part it names - 2 actions - is the best any agent can do.

Two ways of running the same files, each over the same hidden worlds:

* *together*: as LW1 runs its encodings and bklva does by default: one execution of an
  action observes every model of that action (``Domain.sensing_groups``), and the exact
  belief draws from the code shown which part is faulty;
* *apart*: each model sensed by an action of its own (the domain with its sensing groups
  removed), as a one-atom-per-action reading of the file senses: the agent reads the panel
  code by code until one is lit (the last one inferred).

    python benchmarks/hidden_causes.py                       # N = 2 ... 100, docs/hidden-causes.md
    python benchmarks/hidden_causes.py --sizes 5,10 --out /tmp/hc.md --json /tmp/hc.json   # a quick look

Each run is verified by bklva's independent replay; the page gives the mean and the
largest number of actions per run, the sensing actions, planner calls and seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from bklva.outputs import write_atomic

from _page import add_force, check_partial, command_line, shown_path
from clg import git_revision

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "hidden-causes.md"
DEFAULT_JSON = REPO / "docs" / "data" / "hidden-causes.json"
DEFAULT_SIZES = (2, 5, 10, 20, 50, 100)
DEFAULT_RUNS = 10
EXIT_OK, EXIT_UNSOLVED, EXIT_USAGE = 0, 1, 2
DOMAIN = REPO / "tests" / "data" / "lw1" / "diagnose" / "d.pddl"


def code_table(n: int) -> list[tuple[int, int]]:
    """(code, part) pairs, 1-based: a fixed shuffle, so that code i is not simply part i."""
    import numpy as np

    perm = np.random.default_rng(n).permutation(n)
    return [(int(perm[i]) + 1, i + 1) for i in range(n)]


def write_problem(n: int, folder: Path, runs: int) -> Path:
    """The size-``n`` problem beside the domain, with ``runs`` hidden worlds spread over the parts."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "d.pddl").write_text(DOMAIN.read_text())
    parts = " ".join(f"p{i}" for i in range(1, n + 1))
    codes = " ".join(f"c{i}" for i in range(1, n + 1))
    maps = "\n         ".join(f"(maps c{c} p{p})" for c, p in code_table(n))
    (folder / "p.pddl").write_text(
        f"(define (problem diagnose-{n})\n  (:domain diagnose)\n  (:objects {parts} - part {codes} - code)\n"
        f"  (:init {maps})\n  (:goal (working)))\n")
    k = min(runs, n)
    faulty = sorted({1 + (i * n) // k for i in range(k)})  # evenly spread, first part included
    hidden = "\n".join(f"  (:hidden (faulty p{i}))" for i in faulty)
    (folder / "hidden.pddl").write_text(f"(define (problem diagnose-{n})\n{hidden})\n")
    return folder


def run_size(n: int, runs: int, folder: Path) -> dict:
    from bklva.agent.contingent import AgentConfig
    from bklva.evaluation.contingent import run_contingent
    from bklva.pddl.reader import load_task

    d = write_problem(n, folder / f"diagnose-{n}", runs)
    task, _ = load_task(d / "d.pddl", d / "p.pddl", d / "hidden.pddl")
    out = {"size": n, "modes": {}}
    for mode, t in (("together", task), ("apart", replace(task, domain=replace(task.domain, sensing_groups=())))):
        start = time.perf_counter()
        records = run_contingent(t, agent=AgentConfig())
        out["modes"][mode] = {
            "runs": len(records), "solved": sum(r.solved for r in records),
            "verified": sum(r.verified == "ok" for r in records),
            "actions": [r.executed for r in records], "sensing": [r.sensing for r in records],
            "calls": [r.planner_calls for r in records],
            "planning_seconds": [r.planning_seconds for r in records],
            "seconds": round(time.perf_counter() - start, 2),
        }
    return out


def _mean(xs) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def markdown(results: list[dict], meta: dict) -> str:
    doc = __doc__.replace("``", "`")
    lines = [
        "# One observation, N hidden causes",
        "",
        f"Written by `benchmarks/hidden_causes.py` from real closed-loop runs of the bklva agent. "
        + doc.split("\n\n")[1].replace("\n", " "),
        "",
        "- *together*: " + doc.split("* *together*: ")[1].split("\n* ")[0].replace("\n  ", " ").strip(),
        "- *apart*: " + doc.split("* *apart*: ")[1].split("\n\n")[0].replace("\n  ", " ").strip(),
        "",
        f"- Command (from the repository root): `{meta['command']}`",
        f"- Date: {meta['date']}; code: bklva {meta['revision']}; {meta['seconds']} s in all",
        f"- Machine: {meta['machine']} (shared with other work: seconds are noisy)",
        f"- Hidden worlds: up to {meta['runs']} per size, the faulty part spread evenly over the parts "
        "(every part where N is at most that); every run verified by the independent replay",
        "",
        "| N | runs | solved together | apart | actions/run together | max | apart | max | sensing together | apart "
        "| planner calls together | apart | planning s/run together | apart |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        t, a = r["modes"]["together"], r["modes"]["apart"]
        lines.append(
            f"| {r['size']} | {t['runs']} | {t['solved']} | {a['solved']} | {_mean(t['actions']):.1f} | "
            f"{max(t['actions'])} | {_mean(a['actions']):.1f} | {max(a['actions'])} | {_mean(t['sensing']):.1f} | "
            f"{_mean(a['sensing']):.1f} | {_mean(t['calls']):.1f} | {_mean(a['calls']):.1f} | "
            f"{_mean(t['planning_seconds']):.3f} | {_mean(a['planning_seconds']):.3f} |")
    two = all(max(r["modes"]["together"]["actions"]) <= 2 and r["modes"]["together"]["solved"]
              == r["modes"]["together"]["runs"] for r in results)
    sizes = ", ".join(str(r["size"]) for r in results)
    lines += ["", "## Target (issue 17)", "",
              f"- About 2 actions per run at every size: {'met' if two else 'missed'} "
              f"(N = {sizes}; together, at most "
              f"{max(max(r['modes']['together']['actions']) for r in results)} actions in any run)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hidden_causes.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", metavar="N,...", default=",".join(map(str, DEFAULT_SIZES)))
    p.add_argument("--runs", metavar="N", type=int, default=DEFAULT_RUNS, help="hidden worlds per size (default 10)")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT)
    p.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON)
    p.add_argument("--files", metavar="DIR", type=Path,
                   help="write the generated problems here (default: a temporary folder)")
    add_force(p)
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        p.error(f"--sizes expects whole numbers separated by commas, got {args.sizes!r}")
    if not sizes or min(sizes) < 1 or args.runs < 1:
        p.error("--sizes and --runs must be at least 1")
    check_partial(p, args, [o for o, partial in (("--sizes", tuple(sizes) != DEFAULT_SIZES),
                                                 ("--runs", args.runs != DEFAULT_RUNS)) if partial],
                  (DEFAULT_JSON, DEFAULT_OUT))
    from bklva.evaluation.contingent import machine

    meta = {"command": command_line(), "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "machine": machine(), "revision": git_revision(), "runs": args.runs}
    start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="bklva-causes-") as tmp:
        folder = args.files or Path(tmp)
        for n in sizes:
            r = run_size(n, args.runs, folder)
            results.append(r)
            t, a = r["modes"]["together"], r["modes"]["apart"]
            print(f"N={n}: together {_mean(t['actions']):.1f} actions/run ({t['solved']}/{t['runs']} solved), "
                  f"apart {_mean(a['actions']):.1f} ({a['solved']}/{a['runs']})", file=sys.stderr, flush=True)
    meta["seconds"] = round(time.perf_counter() - start, 1)
    for path in (args.json, args.out):
        path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.json, json.dumps({"meta": meta, "results": results}, indent=1) + "\n", "the runs (--json)")
    write_atomic(args.out, markdown(results, meta), "the page (--out)")
    print(f"hidden_causes.py: page {shown_path(args.out)}", file=sys.stderr)
    ok = all(m["solved"] == m["runs"] for r in results for m in r["modes"].values())
    return EXIT_OK if ok else EXIT_UNSOLVED


if __name__ == "__main__":
    sys.exit(main())
