"""The contingent agent's default search on larger instances: the rule against each search alone.

The default search is chosen per problem and per belief (``bklva.agent.contingent``): the lazy
weighted A* (``WASTAR_SEARCH``) on tasks of at most ``LARGE_TASK`` ground actions or whose belief
starts with at most ``FEW_WORLDS`` worlds, lama-first on the others (``search_for``), and on the weighted A*'s tasks a lazy A* (``ASTAR_SEARCH``, w=1)
wherever the belief has at most ``NEAR_CERTAIN`` possible worlds, where the plan is executed
whole (``search_near_certain``). This script runs, on the same hidden worlds of each instance,
four agents that differ only in that: *default* (the rule), *before* (the rule as it was, by
the number of ground actions alone and without the A*), *lama-first* (`--alias lama-first`) and *wastar*
(the weighted A* on every task and belief, `AgentConfig(search_by_size=False,
near_certain=False)`), with the agent's other defaults (sensing on the way, tests chosen by
information). The instances are larger ones of the CLG families written by
`benchmarks/generate.py` (wumpus 8x8 and 10x10, doors 9x9), the bundled ones where the searches
differed (wumpus05, wumpus07, clog5, clog7, colorballs-04-1) and, given `--lw1-dir`, LW1's own
encoding of clog p5 with its hidden worlds.

    python benchmarks/search_choice.py --lw1-dir ../shared/benchmarks/lw1   # docs/search-choice.md
    python benchmarks/search_choice.py --runs 2 --only wumpus-8 --out /tmp/sc.md
    python benchmarks/search_choice.py --page-from docs/data/search-choice.json   # the page again, no runs

Target (issue 26, part 2): on every instance the default executes no more actions than
lama-first and plans at most 1.5 times its seconds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from bklva.outputs import write_atomic

from _page import command_line, shown_path
from clg import DEFAULT_CLG, git_revision, loadavg

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "search-choice.md"
DEFAULT_JSON = REPO / "docs" / "data" / "search-choice.json"
# (name, generate.py arguments or a bundled folder, hidden worlds run)
GENERATED = (("wumpus-8", ["wumpus", "--size", "8"], 4), ("wumpus-10", ["wumpus", "--size", "10"], 3),
             ("doors-9", ["doors", "--size", "9"], 4))
BUNDLED = (("wumpus05", "wumpus/wumpus05", 8), ("wumpus07", "wumpus/wumpus07", 10), ("clog5", "clog/clog5", 8),
           ("clog7", "clog/clog7", 10), ("colorballs-04-1", "colorballs/colorballs-04-1", 10))
# LW1's own files (--lw1-dir): (name, domain, problem folder with p.pddl and h.pddl, hidden worlds run)
LW1 = (("lw1 clog p5", "clog/d2.pddl", "clog/p5", 8),)
MODES = ("default", "before", "lama-first", "wastar")
EXIT_OK, EXIT_MISSED, EXIT_USAGE = 0, 1, 2


def load(folder: Path, lw1: tuple[Path, Path] | None = None):
    """The task of a bundled-layout folder, or of LW1's domain and problem folder (its h.pddl's worlds)."""
    from dataclasses import replace

    from bklva.pddl.reader import _read, load_task, parse_hidden

    if lw1 is None:
        hidden = folder / "hidden.pddl"
        return load_task(folder / "d.pddl", folder / "p.pddl", hidden if hidden.exists() else None)[0]
    domain, problem = lw1
    task, _ = load_task(domain, problem / "p.pddl")
    worlds = parse_hidden(_read(problem / "h.pddl"), task.domain, task.problem, str(problem / "h.pddl"))
    return replace(task, problem=replace(task.problem, hidden=worlds))


def run_instance(name: str, folder: Path, runs: int, lw1: tuple[Path, Path] | None = None) -> dict:
    from bklva.agent.contingent import AgentConfig, default_planner
    from bklva.evaluation.contingent import run_contingent
    from bklva.pddl.ground import ground
    from bklva.planners.fast_downward import FastDownwardConfig

    from bklva.agent.contingent import LARGE_TASK
    from bklva.belief.state import initial_belief

    task = load(folder, lw1)
    gtask = ground(task)
    out = {"instance": name, "ground_actions": len(gtask.actions), "worlds": initial_belief(gtask).world_count,
           "modes": {}}
    # the rule as it was: by the number of ground actions alone, no near-certain A*
    was = FastDownwardConfig(alias="lama-first") if out["ground_actions"] > LARGE_TASK else default_planner()
    agents = {"default": (default_planner(), AgentConfig()),
              "before": (was, AgentConfig(near_certain=False)),
              "lama-first": (FastDownwardConfig(alias="lama-first"), AgentConfig()),
              "wastar": (default_planner(), AgentConfig(search_by_size=False, near_certain=False))}
    for mode in MODES:
        planner, agent = agents[mode]
        start = time.perf_counter()
        records = run_contingent(task, runs=runs, planner=planner, agent=agent)
        out["modes"][mode] = {
            "runs": len(records), "solved": sum(r.solved for r in records),
            "actions": [r.executed for r in records], "calls": [r.planner_calls for r in records],
            "planning_seconds": [round(r.planning_seconds, 3) for r in records],
            "seconds": round(time.perf_counter() - start, 1)}
        print(f"{name} {mode}: {sum(out['modes'][mode]['actions'])} actions, "
              f"{sum(out['modes'][mode]['planning_seconds']):.1f} s planning", file=sys.stderr, flush=True)
    return out


def _sum(xs) -> float:
    return float(sum(xs))


def same_search(r: dict, large_task: int, few_worlds: int = 0) -> bool:
    """Whether the rule ran lama-first here and its runs match lama-first's, action for action
    count and call for call count: then the two are one search, and their seconds differ by
    the machine's load alone."""
    d, lama = r["modes"]["default"], r["modes"]["lama-first"]
    few = 0 < r.get("worlds", 0) <= few_worlds
    return (r["ground_actions"] > large_task and not few and d["actions"] == lama["actions"]
            and d["calls"] == lama["calls"])


def verdict(r: dict, large_task: int, few_worlds: int = 0) -> tuple[bool, bool]:
    """(no more actions than lama-first, at most 1.5x its planning seconds) for the default."""
    d, lama = r["modes"]["default"], r["modes"]["lama-first"]
    return (_sum(d["actions"]) <= _sum(lama["actions"]),
            same_search(r, large_task, few_worlds) or _sum(d["planning_seconds"]) <= 1.5 * max(_sum(lama["planning_seconds"]), 1e-9))


def _per_run(r: dict, mode: str, key: str, fmt: str) -> str:
    m = r["modes"].get(mode)
    return fmt.format(_sum(m[key]) / m["runs"]) if m else "–"


def markdown(results: list[dict], meta: dict) -> str:
    doc = __doc__.replace("``", "`").split("\n\n")
    modes = [k for k in MODES if all(k in r["modes"] for r in results)]
    load = meta.get("loadavg")
    lines = ["# The default search on larger instances", "",
             "Written by `benchmarks/search_choice.py` from real closed-loop runs of the bklva agent. "
             + " ".join(d.replace("\n", " ") for d in doc[1:2]), "",
             f"- Command (from the repository root): `{meta['command']}`",
             f"- Date: {meta['date']}; code: bklva {meta['revision']}; {meta['seconds']} s in all",
             f"- Machine: {meta['machine']} (shared with other work: seconds are noisy; the agents run one "
             "after the other on each instance)",
             *([f"- Load average (`os.getloadavg()`, 1/5/15 min) at the start: {' / '.join(map(str, load['start']))}; "
                f"at the end: {' / '.join(map(str, load['end']))}"] if load else []),
             f"- Rule: the weighted A* up to {meta['large_task']} ground actions"
             + (f" or up to {meta['few_worlds']} initial worlds" if meta.get("few_worlds") else "")
             + ", lama-first beyond"
             + (f"; on the weighted A*'s tasks, the A* (w=1) on a belief of at most {meta['near_certain']} worlds"
                if meta.get("near_certain") else ""), "",
             "| instance | ground actions | initial worlds | worlds run | default search | "
             + " | ".join(f"actions/run {k}" if i == 0 else k for i, k in enumerate(modes)) + " | "
             + " | ".join(f"calls/run {k}" if i == 0 else k for i, k in enumerate(modes)) + " | "
             + " | ".join(f"planning s/run {k}" if i == 0 else k for i, k in enumerate(modes)) + " | solved (all) |",
             "|---|---:|---:|---:|---|" + "---:|" * (3 * len(modes) + 1)]
    for r in results:
        m = r["modes"]
        n = m["default"]["runs"]
        few = 0 < r.get("worlds", 0) <= meta.get("few_worlds", 0)
        used = "lama-first" if r["ground_actions"] > meta["large_task"] and not few else "wastar"
        if used == "wastar" and meta.get("near_certain"):
            used += f", A* at <= {meta['near_certain']} worlds"
        cells = [_per_run(r, k, "actions", "{:.2f}") for k in modes]
        cells += [_per_run(r, k, "calls", "{:.1f}") for k in modes]
        cells += [_per_run(r, k, "planning_seconds", "{:.3f}") for k in modes]
        solved = sum(m[k]["solved"] for k in modes)
        counted = f"{r['worlds']:,}" if r.get("worlds") else ("not counted" if "worlds" in r else "–")
        lines.append(f"| {r['instance']} | {r['ground_actions']} | {counted} | {n} | {used} | " + " | ".join(cells)
                     + f" | {solved}/{len(modes) * n} |")
    large = meta["large_task"]
    few = meta.get("few_worlds", 0)
    worse = [r["instance"] for r in results if not verdict(r, large, few)[0]]
    slow = [r["instance"] for r in results if not verdict(r, large, few)[1]]
    same = [r["instance"] for r in results if same_search(r, large, few)]
    ratio = {r["instance"]: _sum(r["modes"]["default"]["planning_seconds"])
             / max(_sum(r["modes"]["lama-first"]["planning_seconds"]), 1e-9) for r in results}
    lines += ["", "## Target (issue 26, part 2)", "",
              "- The default executes no more actions than lama-first on every instance: "
              + ("met." if not worse else "missed on " + ", ".join(worse) + "."),
              "- The default plans at most 1.5 times lama-first's seconds on every instance: "
              + ("met" if not slow else "missed on " + ", ".join(slow))
              + " (default / lama-first: " + ", ".join(f"{k} {v:.2f}" for k, v in ratio.items()) + ")"
              + (f"; on {', '.join(same)} the rule runs lama-first itself and every run matched lama-first's in "
                 "actions and planner calls: one search, whose seconds differ between the two passes by the "
                 "machine's load alone" if same else "") + "."]
    for name in worse:
        r = next(x for x in results if x["instance"] == name)
        d, lama = r["modes"]["default"]["actions"], r["modes"]["lama-first"]["actions"]
        lines.append(f"- {name}, world by world (default / lama-first): "
                     + ", ".join(f"{a}/{b}" for a, b in zip(d, lama))
                     + f": fewer actions on {sum(a < b for a, b in zip(d, lama))} worlds, more on "
                     f"{sum(a > b for a, b in zip(d, lama))}.")
        family = name.rstrip("0123456789-")
        kin = [x for x in results if x["instance"] != name and x["instance"].startswith(family)
               and _sum(x["modes"]["default"]["actions"]) < _sum(x["modes"]["lama-first"]["actions"])]
        if kin:
            lines.append(
                f"  - Why the rule keeps the weighted A* there: on "
                + ", ".join(f"{x['instance']} ({_per_run(x, 'default', 'actions', '{:.2f}')} against lama-first's "
                            f"{_per_run(x, 'lama-first', 'actions', '{:.2f}')})" for x in kin)
                + " it executes fewer actions than lama-first, and no rule tried told the two apart: on both, "
                "lama-first's first plan is the shorter by a sensing action and holds in more of the initial worlds, "
                "and taking at each replan the shorter, or the likelier, of the two searches' plans executed more "
                "actions on " + name + " than either search alone (see the comment on `ASTAR_SEARCH` in "
                "`bklva.agent.contingent`).")
    if "before" in modes:
        lines += ["", "## Before and after: the rule as it was (by ground actions alone, no A*) and now", ""]
        for r in results:
            d, b = r["modes"]["default"]["actions"], r["modes"]["before"]["actions"]
            fewer, more = sum(x < y for x, y in zip(d, b)), sum(x > y for x, y in zip(d, b))
            lines.append(f"- {r['instance']}: {_sum(b) / len(b):.2f} -> {_sum(d) / len(d):.2f} actions per run"
                         + (f" (fewer on {fewer} world(s), more on {more})" if fewer or more else " (every world the same)")
                         + f"; planning {_sum(r['modes']['before']['planning_seconds']) / len(b):.3f} -> "
                         f"{_sum(r['modes']['default']['planning_seconds']) / len(d):.3f} s per run.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="search_choice.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--clg", metavar="DIR", type=Path, default=DEFAULT_CLG)
    p.add_argument("--only", metavar="SUBSTRING", help="run only instances whose name contains it")
    p.add_argument("--runs", metavar="N", type=int, help="at most N hidden worlds per instance")
    p.add_argument("--lw1-dir", metavar="DIR", type=Path,
                   help="LW1's benchmarks/lw1 folder: also run its clog p5 (see docs/lw1-files.md)")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT)
    p.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON)
    p.add_argument("--page-from", metavar="FILE", type=Path, help="write the page again from an earlier --json file")
    args = p.parse_args(argv)
    if args.page_from is not None:
        doc = json.loads(args.page_from.read_text())
        write_atomic(args.out, markdown(doc["results"], doc["meta"]), "the page (--out)")
        return EXIT_OK
    if args.runs is not None and args.runs < 1:
        p.error("--runs must be at least 1")
    from bklva.agent.contingent import FEW_WORLDS, LARGE_TASK, NEAR_CERTAIN
    from bklva.evaluation.contingent import machine

    meta = {"command": command_line(), "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "machine": machine(), "revision": git_revision(), "large_task": LARGE_TASK, "near_certain": NEAR_CERTAIN,
            "few_worlds": FEW_WORLDS,
            "loadavg": {"start": loadavg()}}
    start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="bklva-search-") as tmp:
        todo = []
        for name, gen, runs in GENERATED:
            if args.only is None or args.only in name:
                folder = Path(tmp) / name
                subprocess.run([sys.executable, str(REPO / "benchmarks" / "generate.py"), *gen, "--out", str(folder)],
                               check=True, stdout=subprocess.DEVNULL)
                todo.append((name, folder, runs, None))
        todo += [(name, args.clg / rel, runs, None) for name, rel, runs in BUNDLED if args.only is None or args.only in name]
        if args.lw1_dir is not None:
            todo += [(name, args.lw1_dir / problem, runs, (args.lw1_dir / domain, args.lw1_dir / problem))
                     for name, domain, problem, runs in LW1 if args.only is None or args.only in name]
        if not todo:
            p.error(f"no instance matches --only {args.only!r}")
        for name, folder, runs, lw1 in todo:
            results.append(run_instance(name, folder, min(runs, args.runs or runs), lw1))
    meta["seconds"] = round(time.perf_counter() - start, 1)
    meta["loadavg"]["end"] = loadavg()
    for path in (args.json, args.out):
        path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.json, json.dumps({"meta": meta, "results": results}, indent=1) + "\n", "the runs (--json)")
    write_atomic(args.out, markdown(results, meta), "the page (--out)")
    print(f"search_choice.py: page {shown_path(args.out)}", file=sys.stderr)
    return EXIT_OK if all(all(verdict(r, LARGE_TASK, FEW_WORLDS)) for r in results) else EXIT_MISSED


if __name__ == "__main__":
    sys.exit(main())
