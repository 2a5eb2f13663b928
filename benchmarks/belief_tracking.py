"""Beliefs too large to enumerate: the factored belief beside the enumerated and the literal one.

bklva tracks the belief exactly by enumerating its worlds up to a limit (``--max-worlds``,
100,000 by default). Past it, the belief is kept as a product of the independent parts of
the initial clauses, each enumerated (``bklva.belief.factored``), as long as every part
fits under the limit; past that, as known literals only (``LiteralBelief``). On the
bundled CLG instances the enumerated belief always fits, so to see what each tracking
costs in plan quality this script runs every instance three times on the same hidden
worlds, with the limit set so that each of the three is used:

* *enumerated*: the default limit;
* *factored*: the limit set to the size of the largest part (so an instance of several
  parts cannot be enumerated whole);
* *literal*: the limit one below that (no part may be enumerated).

An instance of one part is the same under *enumerated* and *factored*. The page gives,
per instance, the parts, which belief each run used, and the solved runs, actions per
run and planning seconds per run of each.

    python benchmarks/belief_tracking.py                     # docs/belief-tracking.md
    python benchmarks/belief_tracking.py --only clog --runs 3 --out /tmp/bt.md --json /tmp/bt.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime
from pathlib import Path

from bklva.outputs import write_atomic

from _page import add_force, check_partial, command_line, shown_path
from clg import DEFAULT_CLG, git_revision, instances_or_why

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "belief-tracking.md"
DEFAULT_JSON = REPO / "docs" / "data" / "belief-tracking.json"
DEFAULT_RUNS = 10
EXIT_OK, EXIT_UNSOLVED, EXIT_USAGE = 0, 1, 2
MODES = ("enumerated", "factored", "literal")


def run_instance(name: str, folder: Path, runs: int) -> dict:
    import numpy as np

    from bklva.agent.contingent import AgentConfig
    from bklva.belief.factored import components
    from bklva.belief.state import DEFAULT_MAX_WORLDS, initial_belief
    from bklva.belief.worlds import enumerate_worlds
    from bklva.evaluation.contingent import run_contingent
    from bklva.pddl.ground import ground
    from bklva.pddl.reader import load_task

    hidden = folder / "hidden.pddl"
    task, _ = load_task(folder / "d.pddl", folder / "p.pddl", hidden if hidden.exists() else None)
    g = ground(task)
    parts = sorted((len(enumerate_worlds(a, c, DEFAULT_MAX_WORLDS) or ()) for a, c in components(g.uncertain, g.clauses)),
                   reverse=True)
    largest = parts[0] if parts else 1
    limits = {"enumerated": DEFAULT_MAX_WORLDS, "factored": largest, "literal": max(largest - 1, 1)}
    out = {"instance": name, "parts": parts, "worlds": len(initial_belief(g)), "modes": {}}
    for mode, limit in limits.items():
        start = time.perf_counter()
        kind = type(initial_belief(g, limit)).__name__
        records = run_contingent(task, runs=runs, seed=0, agent=AgentConfig(max_worlds=limit))
        out["modes"][mode] = {
            "max_worlds": limit, "belief": kind, "runs": len(records), "solved": sum(r.solved for r in records),
            "actions": float(np.mean([r.executed for r in records])),
            "physical": float(np.mean([r.executed - r.sensing for r in records])),
            "planning_seconds": float(np.mean([r.planning_seconds for r in records])),
            "seconds": round(time.perf_counter() - start, 2),
        }
    return out


KIND = {"Belief": "enumerated", "FactoredBelief": "factored", "LiteralBelief": "literal"}


def markdown(results: list[dict], meta: dict) -> str:
    doc = __doc__.replace("``", "`")
    intro = doc.split("\n\n")[1].replace("\n", " ")
    bullets = doc.split("\n\n")[2].split("\n\n")[0]
    lines = [
        "# Belief tracking past the limit on worlds",
        "",
        f"Written by `benchmarks/belief_tracking.py` from real closed-loop runs of the bklva agent. {intro}",
        "",
        *[("- " + b.replace("\n  ", " ").strip()) for b in bullets.split("* ")[1:]],
        "",
        "Sensing on the way and likelihood costs need the worlds themselves, so the factored and literal runs "
        "plan without them; the world-tagged translation too (which `localize` needs: its one part is its whole "
        "belief, so only the literal run goes without it).",
        "",
        f"- Command (from the repository root): `{meta['command']}`",
        f"- Date: {meta['date']}; code: bklva {meta['revision']}; {meta['seconds']} s in all",
        f"- Machine: {meta['machine']} (shared with other work: seconds are noisy)",
        f"- Worlds: the first {meta['runs']} hidden worlds of each instance (sampled from the initial belief, seed 0, "
        "where an instance has none); every run verified by the independent replay",
        "",
        "| instance | parts (worlds each) | worlds | solved enumerated | factored | literal | actions enumerated "
        "| factored | literal | planning s/run enumerated | factored | literal |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        m = r["modes"]
        parts = " x ".join(map(str, r["parts"][:8])) + (" x ..." if len(r["parts"]) > 8 else "")

        def solved(x):
            note = "" if KIND[x["belief"]] == mode_of(x) else f" ({KIND[x['belief']]})"
            return f"{x['solved']}/{x['runs']}{note}"

        def mode_of(x):
            return next(k for k, v in m.items() if v is x)

        lines.append(f"| {r['instance']} | {parts} | {r['worlds']} | " + " | ".join(solved(m[k]) for k in MODES)
                     + " | " + " | ".join(f"{m[k]['actions']:.1f}" for k in MODES)
                     + " | " + " | ".join(f"{m[k]['planning_seconds']:.3f}" for k in MODES) + " |")
    same = [r["instance"] for r in results if len(r["parts"]) > 1
            and r["modes"]["factored"]["solved"] == r["modes"]["factored"]["runs"]
            and r["modes"]["factored"]["actions"] <= r["modes"]["literal"]["actions"] + 1e-9]
    better = [f"{r['instance']} ({r['modes']['literal']['actions']:.1f} -> {r['modes']['factored']['actions']:.1f})"
              for r in results if len(r["parts"]) > 1
              and r["modes"]["factored"]["actions"] < r["modes"]["literal"]["actions"] - 1e-9]
    lost = [f"{r['instance']} ({r['modes']['literal']['solved']}/{r['modes']['literal']['runs']})" for r in results
            if r["modes"]["literal"]["solved"] < r["modes"]["literal"]["runs"]]
    lines += [
        "",
        "A cell in brackets names the belief a run used where it is not the column's (one part: the factored "
        "limit lets the whole belief be enumerated).",
        "",
        "- Instances of several parts solved with the factored belief, in no more actions than with known "
        "literals: " + (", ".join(same) or "none") + ".",
        "- Fewer actions with the factored belief than with known literals: " + (", ".join(better) or "none") + ".",
        "- Runs known literals alone do not solve: " + (", ".join(lost) or "none") + ".",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="belief_tracking.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--clg", metavar="DIR", type=Path, default=DEFAULT_CLG)
    p.add_argument("--runs", metavar="N", type=int, default=DEFAULT_RUNS, help="hidden worlds per instance (default 10)")
    p.add_argument("--only", metavar="SUBSTRING")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT)
    p.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON)
    add_force(p)
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("--runs must be at least 1")
    check_partial(p, args, [o for o, partial in (("--only", args.only is not None), ("--runs", args.runs != DEFAULT_RUNS))
                            if partial], (DEFAULT_JSON, DEFAULT_OUT))
    instances, why = instances_or_why(args.clg, args.only)
    if why:
        print(f"belief_tracking.py: error: {why}", file=sys.stderr)
        return EXIT_USAGE
    from bklva.evaluation.contingent import machine

    meta = {"command": command_line(), "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "machine": machine(), "revision": git_revision(), "runs": args.runs}
    start = time.perf_counter()
    results = []
    for name, folder in instances:
        r = run_instance(name, Path(folder), args.runs)
        results.append(r)
        print(f"{name}: " + ", ".join(f"{k} {v['solved']}/{v['runs']} {v['actions']:.1f}" for k, v in r["modes"].items()),
              file=sys.stderr, flush=True)
    meta["seconds"] = round(time.perf_counter() - start, 1)
    for path in (args.json, args.out):
        path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.json, json.dumps({"meta": meta, "results": results}, indent=1) + "\n", "the runs (--json)")
    write_atomic(args.out, markdown(results, meta), "the page (--out)")
    print(f"belief_tracking.py: page {shown_path(args.out)}", file=sys.stderr)
    ok = all(r["modes"][k]["solved"] == r["modes"][k]["runs"] for r in results for k in ("enumerated", "factored"))
    return EXIT_OK if ok else EXIT_UNSOLVED


if __name__ == "__main__":
    sys.exit(main())
