"""Closed-loop benchmark of the bklva agent on the CLG contingent-planning problems.

For every instance ``<family>/<instance>/`` of the CLG folder (``d.pddl``, ``p.pddl``
and usually ``hidden.pddl``) the agent is run once per hidden true world: it plans
over its belief with Fast Downward, acts, senses and replans until it reaches the
goal or gives up, and an independent check replays the executed actions in the true
world. A run counts as solved only when both agree. Instances without hidden worlds
are run on worlds sampled from the initial belief (10 by default, seed 0).

Per instance the script records the number of runs, how many were solved, the mean
number of executed actions, sensing actions and planner calls per run, the mean
planning and wall-clock seconds per run, and for every unsolved run its world index,
the agent's reason and the independent check's verdict. It writes a markdown report
(``docs/benchmarks.md`` by default) and optionally a JSON file, and prints progress
to stderr as instances finish.

Exit status: 0 when every run was solved, 1 otherwise, 2 on a usage error (such as a
missing benchmark folder).

    python benchmarks/clg.py                         # everything, 2 worker processes
    python benchmarks/clg.py --only doors5 --out /tmp/doors5.md
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from datetime import datetime
from pathlib import Path

from _page import add_force, check_partial, command_line, shown_path, shown_text

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CLG = REPO.parent / "shared" / "benchmarks" / "clg"
DEFAULT_OUT = REPO / "docs" / "benchmarks.md"
SAMPLED_RUNS = 10
SEED = 0
EXIT_OK, EXIT_UNSOLVED, EXIT_USAGE = 0, 1, 2
BUSY_SHARE = 0.05  # other processes' share of the CPU above which the report warns about timings


# --------------------------------------------------------------------------- worker side

def run_instance(name: str, folder: str, runs: int | None, planner_input: str, before: bool = False) -> dict:
    """Run one instance over its hidden worlds in this (worker) process; returns a plain dict.

    ``before`` runs the planning path as it was before the direct search binary, the
    relevance analysis and the incremental translation: the SAS+ task of every fluent,
    through Fast Downward's driver, translated afresh at every replan.

    Any failure to load or run the instance is returned as ``error`` rather than raised,
    so one broken instance does not stop the benchmark.
    """
    from bklva.compile.incremental import set_incremental_default
    from bklva.evaluation.contingent import run_contingent, summarize
    from bklva.pddl.reader import load_task

    set_incremental_default(not before)
    from bklva.agent.contingent import default_planner

    # the same search on both paths, so that only the planning path differs
    planner = (default_planner(via="sas-driver", relevant_only=False) if before
               else default_planner(via=planner_input))

    start = time.perf_counter()
    d = Path(folder)
    hidden_file = d / "hidden.pddl"
    result = {"instance": name, "folder": shown_path(folder), "warnings": [], "error": None}
    marks: dict[str, float] = {}

    def progress(stage, _n) -> None:
        """Start-up as ``run_contingent`` reports it: grounding done (None), then the first
        translation, which follows the initial belief and the agent's set-up."""
        if stage is None:
            marks.setdefault("grounded", time.perf_counter())
        elif stage == "translate":
            marks.setdefault("planning", time.perf_counter())

    try:
        task, warnings = load_task(d / "d.pddl", d / "p.pddl", hidden_file if hidden_file.exists() else None)
        marks["read"] = time.perf_counter()
        result["warnings"] = [shown_text(w) for w in warnings]
        available = len(task.problem.hidden)
        if available:
            result["hidden_source"] = "hidden.pddl" if hidden_file.exists() else "p.pddl"
        else:
            result["hidden_source"] = "sampled"
        result["worlds_available"] = available
        records = run_contingent(task, runs=runs, seed=SEED, planner=planner, progress=progress)
    except Exception as exc:  # reported in the table, never a crash of the whole benchmark
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["seconds"] = round(time.perf_counter() - start, 2)
        return result
    result["summary"] = summarize(records)
    result["startup"] = startup_seconds(start, marks)
    result["per_world"] = [[r.executed, r.planner_calls] for r in records]
    result["unsolved"] = [
        {"world": r.world, "reason": r.reason, "verified": r.verified, "hidden": list(r.hidden)}
        for r in records if not r.solved
    ]
    result["seconds"] = round(time.perf_counter() - start, 2)
    return result


def startup_seconds(start: float, marks: dict[str, float]) -> dict[str, float] | None:
    """Seconds of start-up, each part apart, as ``benchmarks/startup.py`` times them: *read* (the
    PDDL files), *ground* (the ground task) and *belief* (the hidden worlds' check, the initial
    belief and the agent's set-up, up to its first translation); None where a part did not end."""
    if not all(k in marks for k in ("read", "grounded", "planning")):
        return None
    return {"read": round(marks["read"] - start, 4), "ground": round(marks["grounded"] - marks["read"], 4),
            "belief": round(marks["planning"] - marks["grounded"], 4)}


# --------------------------------------------------------------------------- driver side

def find_instances(clg: Path, only: str | None) -> list[tuple[str, Path]]:
    """``(family/instance, folder)`` for every folder two levels down holding d.pddl and p.pddl."""
    found = []
    for problem in sorted(clg.glob("*/*/p.pddl")):
        folder = problem.parent
        name = f"{folder.parent.name}/{folder.name}"
        if (folder / "d.pddl").is_file() and (only is None or only in name):
            found.append((name, folder))
    return found


def instances_or_why(clg: Path, only: str | None) -> tuple[list[tuple[str, Path]], str | None]:
    """The instances under ``clg`` (``find_instances``), or why there are none, for a one-line error."""
    if not clg.is_dir():
        return [], f"CLG benchmark folder not found: {clg} (pass --clg DIR)"
    instances = find_instances(clg, only)
    if not instances:
        what = f"matching --only {only!r} " if only else ""
        return [], f"no instances {what}under {clg} (expected <family>/<instance>/p.pddl and d.pddl)"
    return instances, None


def cpu_busy_seconds() -> float | None:
    """Seconds of CPU time the whole machine has spent busy since boot (Linux only)."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def own_cpu_seconds() -> float:
    """CPU seconds of this process and every descendant it (or they) waited for."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        u = resource.getrusage(who)
        total += u.ru_utime + u.ru_stime
    return total






def loadavg() -> list[float] | None:
    """The machine's load average over 1, 5 and 15 minutes (None where the system has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def git_revision() -> str | None:
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "src"],
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head} (with uncommitted changes under src/)" if dirty else head


def worlds_cell(r: dict) -> str:
    if r.get("error"):
        return "–"
    n = r["summary"]["runs"]
    if r["hidden_source"] == "sampled":
        return f"{n} sampled"
    cell = str(n) if n == r["worlds_available"] else f"{n} of {r['worlds_available']}"
    return cell + (" (in p.pddl)" if r["hidden_source"] == "p.pddl" else "")


def table(results: list[dict]) -> list[str]:
    lines = [
        "| instance | worlds | solved | mean actions | mean sensing | mean planner calls "
        "| mean planning s/run | mean wall s/run | start-up s: read | ground | belief | instance total s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    starts = {"read": 0.0, "ground": 0.0, "belief": 0.0}
    runs = solved = 0
    sums = dict.fromkeys(("mean_executed", "mean_sensing", "mean_planner_calls",
                          "mean_planning_seconds", "mean_wall_seconds"), 0.0)
    for r in results:
        if r.get("error"):
            lines.append(f"| {r['instance']} | – | **error** | – | – | – | – | – | – | – | – | {r['seconds']:.1f} |")
            continue
        up = r.get("startup")
        for k in starts:
            starts[k] += up[k] if up else 0.0
        s = r["summary"]
        runs += s["runs"]
        solved += s["solved"]
        for k in sums:
            sums[k] += s[k] * s["runs"]
        mark = "" if s["solved"] == s["runs"] else "**"
        lines.append(
            f"| {r['instance']} | {worlds_cell(r)} | {mark}{s['solved']}{mark} | {s['mean_executed']:.1f} "
            f"| {s['mean_sensing']:.1f} | {s['mean_planner_calls']:.1f} | {s['mean_planning_seconds']:.3f} "
            f"| {s['mean_wall_seconds']:.3f} | {startup_cells(up)} | {r['seconds']:.1f} |"
        )
    if runs:
        m = {k: v / runs for k, v in sums.items()}
        label = f"all ({len(results)} instance{'s' if len(results) != 1 else ''})"
        lines.append(
            f"| **{label}** | {runs} | {solved} | {m['mean_executed']:.1f} "
            f"| {m['mean_sensing']:.1f} | {m['mean_planner_calls']:.1f} | {m['mean_planning_seconds']:.3f} "
            f"| {m['mean_wall_seconds']:.3f} | {starts['read']:.2f} | {starts['ground']:.2f} | {starts['belief']:.2f} | |"
        )
    return lines


def startup_cells(up: dict | None) -> str:
    """The read, ground and belief seconds of one instance's start-up, as table cells."""
    return " | ".join(f"{up[k]:.3f}" for k in ("read", "ground", "belief")) if up else "– | – | –"


def startup_total(up: dict | None) -> str:
    return f"{sum(up[k] for k in ('read', 'ground', 'belief')):.3f}" if up else "–"


def _summed_lines(before: list[dict], after: list[dict]) -> list[str]:
    """Planning and run seconds summed over every run of both passes (the total wall time also holds
    the workers' start, grounding, and the time one worker waits for the other at the end)."""
    by_name = {r["instance"]: r for r in before if not r.get("error")}
    sums = {"planning": [0.0, 0.0], "run": [0.0, 0.0]}
    for r in after:
        b = by_name.get(r["instance"])
        if r.get("error") or b is None:
            continue
        for i, s in enumerate((b["summary"], r["summary"])):
            sums["planning"][i] += s["mean_planning_seconds"] * s["runs"]
            sums["run"][i] += s["mean_wall_seconds"] * s["runs"]
    (pb, pa), (wb, wa) = sums["planning"], sums["run"]
    if not (pb and wb):
        return []
    return [f"- Planner calls' seconds summed over every run: before {pb:.1f} s, after {pa:.1f} s ({pa / pb:.3f} of before)",
            f"- Runs' wall seconds summed (each run from its first plan to its end): before {wb:.1f} s, after "
            f"{wa:.1f} s ({wa / wb:.3f} of before); the rest of a pass's wall time is the workers' start, grounding "
            "each instance, the replay checks and the time one worker waits for the other at the end"]


def comparison(before: list[dict], after: list[dict], meta: dict) -> list[str]:
    """Before/after table: the same instances and worlds, the previous planning path and the current one."""
    b_total, a_total = meta["before_seconds"], meta["total_seconds"]
    lines = [
        "## Before and after",
        "",
        "Both passes ran in this one invocation, on the same machine, one after the other (`--before`). "
        "*Before* is the planning path as it was: every replan translated afresh, the SAS+ task of every "
        "fluent handed to Fast Downward's driver (`via=\"sas-driver\"`, `relevant_only=False`, incremental "
        "translation off). *After* is the current default: the search binary run directly on the relevant "
        "part of the SAS+ task, translations reused between replans where a fresh one would be identical. "
        "*worlds same* counts the worlds whose run executed the same number of actions with the same number "
        "of planner calls in both passes; *worse* those with more of either.",
        "",
        f"- Total wall time: before {b_total:.1f} s, after {a_total:.1f} s "
        f"({a_total / b_total:.2f} of before; target at most 1/3)" if b_total else "- Total wall time: n/a",
        *_summed_lines(before, after),
        "",
        "| instance | solved before | solved after | mean actions before | after | mean calls before | after "
        "| worlds same | worse | planning s/run before | after | start-up s before | after | instance s before | after |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    by_name = {r["instance"]: r for r in before}
    for r in after:
        b = by_name.get(r["instance"])
        if r.get("error") or b is None or b.get("error"):
            lines.append(f"| {r['instance']} | – | – | – | – | – | – | – | – | – | – | – | – | – | – |")
            continue
        sb, sa = b["summary"], r["summary"]
        pairs = list(zip(b.get("per_world", []), r.get("per_world", [])))
        same = sum(1 for x, y in pairs if x == y)
        worse = sum(1 for x, y in pairs if y[0] > x[0] or y[1] > x[1])
        lines.append(
            f"| {r['instance']} | {sb['solved']}/{sb['runs']} | {sa['solved']}/{sa['runs']} "
            f"| {sb['mean_executed']:.1f} | {sa['mean_executed']:.1f} | {sb['mean_planner_calls']:.1f} "
            f"| {sa['mean_planner_calls']:.1f} | {same} | {worse} | {sb['mean_planning_seconds']:.3f} "
            f"| {sa['mean_planning_seconds']:.3f} | {startup_total(b.get('startup'))} | {startup_total(r.get('startup'))} "
            f"| {b['seconds']:.1f} | {r['seconds']:.1f} |")
    return lines


def previous_lines(previous: dict, results: list[dict]) -> list[str]:
    """Each instance's actions and planner calls against an earlier run's (``--previous``), world by world."""
    by_name = {r["instance"]: r for r in previous["instances"] if not r.get("error")}
    lines = ["## Against the previous run", "",
             f"*Previous*: `{previous['command']}` at bklva {previous.get('revision')}, {previous['date']}. "
             "*fewer* and *more* count the worlds whose run executed fewer or more actions than there.", "",
             "| instance | mean actions previous | now | fewer | more | mean calls previous | now "
             "| planning s/run previous | now |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    more = []
    for r in results:
        p = by_name.get(r["instance"])
        if r.get("error") or p is None:
            lines.append(f"| {r['instance']} | – | – | – | – | – | – | – | – |")
            continue
        pairs = list(zip(p.get("per_world", []), r.get("per_world", [])))
        n_more = sum(y[0] > x[0] for x, y in pairs)
        more += [r["instance"]] if n_more else []
        sp, sa = p["summary"], r["summary"]
        lines.append(f"| {r['instance']} | {sp['mean_executed']:.3f} | {sa['mean_executed']:.3f} "
                     f"| {sum(y[0] < x[0] for x, y in pairs)} | {n_more} | {sp['mean_planner_calls']:.2f} "
                     f"| {sa['mean_planner_calls']:.2f} | {sp['mean_planning_seconds']:.3f} | {sa['mean_planning_seconds']:.3f} |")
    lines += ["", "- Worlds with more actions than the previous run: "
              + (f"on {', '.join(more)}." if more else "none."),
              "- The previous run's seconds were measured at another time, under another load: compare the "
              "counts, and the seconds only with care."]
    return lines


def unsolved_lines(results: list[dict]) -> list[str]:
    lines = []
    for r in results:
        if r.get("error"):
            lines.append(f"- `{r['instance']}`: the instance did not run: {r['error']}")
            continue
        for u in r["unsolved"]:
            check = "" if u["verified"] == "ok" else f"; independent check: {u['verified']}"
            lines.append(f"- `{r['instance']}` world {u['world']}: {u['reason']}{check}")
    return lines or ["none"]


def markdown(results: list[dict], meta: dict) -> str:
    load = meta.get("load")
    cap = meta["runs_cap"]
    worlds_rule = (f"all hidden worlds; {SAMPLED_RUNS} sampled where there are none" if cap is None
                   else f"at most {cap} (--runs)")
    lines = [
        "# Benchmarks: CLG contingent problems",
        "",
        "Closed-loop runs of the bklva agent on the CLG contingent-planning benchmarks "
        f"(`{meta['clg']}`, see its `SOURCE.md`). Each instance is run once per hidden true world "
        "(from `hidden.pddl`, or from `(:hidden ...)` forms inside `p.pddl`); instances with no "
        f"hidden worlds are run on {SAMPLED_RUNS} worlds sampled from the initial belief (seed {SEED}). "
        "The agent plans over its belief with Fast Downward, executes, senses and replans; a run is "
        "*solved* only when the agent reaches the goal **and** an independent replay of its actions "
        "in the true world confirms it. Means are per run; planning seconds are the time spent in "
        "Fast Downward calls, wall seconds the whole run (grounding excluded). *Start-up* is timed apart, once per "
        "instance, as `benchmarks/startup.py` times it: *read* the PDDL files, *ground* the ground task, *belief* "
        "the hidden worlds' check, the initial belief and the agent's set-up up to its first translation.",
        "",
        f"- Command (from the repository root): `{meta['command']}`" if not meta["command"].startswith("cd ")
        else f"- Command: `{meta['command']}`",
        *([f"- Written again from the run's recorded results: `python benchmarks/clg.py --page-from {meta['page_from']}`"]
          if meta.get("page_from") else []),
        f"- Date: {meta['date']}",
        f"- Machine: {meta['machine']}",
        f"- Code: bklva {meta['revision']}" if meta.get("revision") else "- Code: bklva (revision unknown)",
        f"- Planner: Fast Downward `{meta['alias']}`, {meta['time_limit']:g} s and {meta['memory_limit_mb']} MB "
        f"per call, {meta['planner_input']} input (the search binary directly), relevant part of the SAS+ task, incremental translation; agent defaults (sensing on the way, translation `{meta['translation']}`, "
        f"at most {meta['max_steps']} actions per run"
        + (f"; assumption weight {meta['assumption_weight']:g}, sensing cost {meta['sensing_cost']:g}: the K-translations "
           "with those costs are planned by the cost-aware weighted A* of `bklva.agent.contingent.COST_AWARE_SEARCH`"
           if meta.get("assumption_weight") or meta.get("sensing_cost", 1) != 1 else "") + ")",
        f"- Worlds per instance: {worlds_rule}",
        f"- Parallelism: {meta['workers']} worker process(es), one instance at a time each",
        f"- Total wall time of the benchmark: {meta['total_seconds']:.1f} s" + (f" (and {meta['before_seconds']:.1f} s for the before pass)" if meta.get("before_seconds") else ""),
    ]
    if meta.get("loadavg"):
        lines.append("- Load average (`os.getloadavg()`, 1/5/15 min) at the start: "
                     + " / ".join(f"{x:.2f}" for x in meta["loadavg"]["start"]) + "; at the end: "
                     + " / ".join(f"{x:.2f}" for x in meta["loadavg"]["end"]))
    if load is not None:
        lines.append(
            f"- Machine load: the benchmark used {load['own']:.0f} CPU-seconds; other processes used "
            f"{load['other']:.0f} CPU-seconds ({load['other_share']:.0%} of the machine's capacity over the run)."
        )
        if load["other_share"] >= BUSY_SHARE:
            lines.append("")
            lines.append("**Caveat:** timings were measured while other work ran on the machine, so the "
                         "seconds columns are pessimistic and noisy (the counts would change only if a "
                         "planner call hit its time limit).")
    warnings = [f"- `{r['instance']}`: {w}" for r in results for w in r["warnings"]] or ["none"]
    if meta.get("before"):
        lines += ["", *comparison(meta["before"], results, meta)]
    if meta.get("previous"):
        lines += ["", *previous_lines(meta["previous"], results)]
    lines += ["", "## Results", "", *table(results), "", "## Unsolved runs", "", *unsolved_lines(results),
              "", "## Reader warnings", "", *warnings, ""]
    return "\n".join(lines)


def write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="clg.py", description="Run the bklva closed-loop agent on every CLG benchmark instance and "
        "write a markdown report.")
    p.add_argument("--clg", metavar="DIR", type=Path, default=DEFAULT_CLG,
                   help=f"CLG benchmark folder (default: {shown_path(DEFAULT_CLG)})")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT,
                   help=f"markdown report to write (default: {shown_path(DEFAULT_OUT)})")
    p.add_argument("--workers", metavar="N", type=int, default=2, help="instances run in parallel (default 2)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a process pool (default); ray: Ray tasks, see docs/distributed.md")
    p.add_argument("--ray-address", metavar="ADDR", help="a running Ray cluster (default: start a local Ray)")
    p.add_argument("--only", metavar="SUBSTRING", help="run only instances whose family/instance name contains it")
    p.add_argument("--runs", metavar="N", type=int, default=None,
                   help=f"at most N hidden worlds per instance (default: all; {SAMPLED_RUNS} sampled "
                        "worlds when an instance has none)")
    p.add_argument("--planner-input", choices=("sas", "pddl"), default="sas",
                   help="hand Fast Downward SAS+ (search only, default) or PDDL (translator and search)")
    p.add_argument("--before", action="store_true",
                   help="first run every instance on the previous planning path (driver, all fluents, no "
                        "incremental translation) and report both passes side by side")
    p.add_argument("--json", metavar="FILE", type=Path,
                   help="also write per-instance summaries and every unsolved run's reason as JSON")
    p.add_argument("--previous", metavar="FILE", type=Path,
                   help="an earlier run's --json file: the page compares each instance's actions and planner "
                        "calls with it, world by world")
    p.add_argument("--page-from", metavar="FILE", type=Path,
                   help="write the report again from an earlier --json file (no runs)")
    add_force(p)
    args = p.parse_args(argv)
    check_partial(p, args, [o for o, partial in (("--only", args.only is not None), ("--runs", args.runs is not None)) if partial], (DEFAULT_OUT,))  # quick looks stay out of docs
    if args.workers < 1:
        p.error("--workers must be at least 1")
    if args.runs is not None and args.runs < 1:
        p.error("--runs must be at least 1")
    return args


def _worker_failed(name: str, why: str) -> dict:
    return {"instance": name, "error": f"worker failed: {why}", "seconds": 0.0, "warnings": []}


def local_outcomes(futures: dict):
    for fut in as_completed(futures):
        name = futures[fut]
        try:
            yield name, fut.result()
        except Exception as exc:  # the worker process itself died
            yield name, _worker_failed(name, f"{type(exc).__name__}: {exc}")


def ray_outcomes(address: str | None, workers: int, calls: list[tuple]):
    """The instances as Ray tasks (bklva.app.backends): a lost worker's instance runs again."""
    from bklva.errors import BklvaError
    from bklva.app.backends import Failed, RayBackend

    try:
        with RayBackend(address, workers=workers) as backend:
            for i, r in backend.map(run_instance, calls):
                yield calls[i][0], _worker_failed(calls[i][0], r.reason) if isinstance(r, Failed) else r
    except BklvaError as exc:
        raise SystemExit(fail(str(exc))) from None


def search_rule() -> str:
    """The default search as the page names it (``bklva.agent.contingent``)."""
    from bklva.agent.contingent import FEW_WORLDS, LARGE_TASK, NEAR_CERTAIN

    return ("lazy weighted A* (w=2, lama-first's heuristics: bklva.agent.contingent.WASTAR_SEARCH); lazy A* (w=1, "
            f"ASTAR_SEARCH) on a belief of at most {NEAR_CERTAIN} worlds; lama-first on tasks of more than "
            f"{LARGE_TASK} ground actions whose belief starts with more than {FEW_WORLDS} worlds "
            "(bklva.agent.contingent.search_for)")


def fail(msg: str) -> int:
    print(f"clg.py: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.page_from is not None:
        try:
            doc = json.loads(args.page_from.read_text())
            meta, ordered = doc["meta"], doc["instances"]
        except (OSError, ValueError, KeyError) as exc:
            return fail(f"cannot read {args.page_from}: {exc}")
        meta["page_from"] = shown_path(args.page_from)
        write_text(args.out, markdown(ordered, meta))
        print(f"clg.py: report {shown_path(args.out)} written from {shown_path(args.page_from)}", file=sys.stderr)
        return EXIT_OK
    instances, why = instances_or_why(args.clg, args.only)
    if why:
        return fail(why)

    from bklva.agent.contingent import AgentConfig, default_planner
    from bklva.evaluation.contingent import machine

    planner, agent = default_planner(via=args.planner_input), AgentConfig()
    workers = min(args.workers, len(instances))
    meta = {
        "command": command_line(),
        "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "machine": machine(),
        "revision": git_revision(),
        "clg": shown_path(args.clg),
        "workers": workers,
        "alias": planner.alias or search_rule(),
        "time_limit": planner.time_limit,
        "memory_limit_mb": planner.memory_limit_mb,
        "planner_input": planner.via,
        "translation": agent.translation,
        "max_steps": agent.max_steps,
        "assumption_weight": agent.assumption_weight,
        "sensing_cost": agent.sensing_cost,
        "runs_cap": args.runs,
    }
    print(f"clg.py: {len(instances)} instance(s), {workers} worker(s)", file=sys.stderr, flush=True)
    busy0, own0 = cpu_busy_seconds(), own_cpu_seconds()
    load_start = loadavg()

    def run_pass(before: bool) -> dict[str, dict] | None:
        label = "before: " if before else ("after: " if args.before else "")
        results: dict[str, dict] = {}
        calls = [(name, str(folder), args.runs, args.planner_input, before) for name, folder in instances]
        pool = None
        start = time.perf_counter()
        try:
            if args.backend == "ray":
                outcomes = ray_outcomes(args.ray_address, workers, calls)
            else:
                # spawn: each worker starts a fresh interpreter and imports bklva itself
                pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
                outcomes = local_outcomes({pool.submit(run_instance, *call): call[0] for call in calls})
            for name, r in outcomes:
                results[name] = r
                for w in r["warnings"]:
                    if not before:
                        print(f"clg.py: warning: {name}: {w}", file=sys.stderr)
                if r["error"]:
                    status = f"ERROR {r['error']}"
                else:
                    s = r["summary"]
                    status = f"{s['solved']}/{s['runs']} solved"
                print(f"{label}[{len(results)}/{len(instances)}] {name}: {status} ({r['seconds']:.1f} s, "
                      f"{time.perf_counter() - start:.0f} s elapsed)", file=sys.stderr, flush=True)
        except KeyboardInterrupt:
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
            print("clg.py: interrupted", file=sys.stderr)
            return None
        if pool is not None:
            pool.shutdown()
        results["__seconds__"] = round(time.perf_counter() - start, 1)
        return results

    if args.before:
        before = run_pass(True)
        if before is None:
            return 130
        meta["before_seconds"] = before.pop("__seconds__")
        meta["before"] = [before[name] for name, _ in instances]
    results = run_pass(False)
    if results is None:
        return 130
    meta["total_seconds"] = results.pop("__seconds__")
    busy1 = cpu_busy_seconds()
    if load_start is not None:
        meta["loadavg"] = {"start": load_start, "end": loadavg()}
    if busy0 is not None and busy1 is not None:
        own = own_cpu_seconds() - own0
        other = max(0.0, (busy1 - busy0) - own)
        capacity = (meta["total_seconds"] + meta.get("before_seconds", 0.0)) * (os.cpu_count() or 1)
        meta["load"] = {"own": own, "other": other, "other_share": other / capacity if capacity else 0.0}

    ordered = [results[name] for name, _ in instances]
    if args.previous is not None:
        try:
            doc = json.loads(args.previous.read_text())
            meta["previous"] = {"command": doc["meta"]["command"], "revision": doc["meta"].get("revision"),
                                "date": doc["meta"]["date"], "file": shown_path(args.previous),
                                "instances": [{k: r.get(k) for k in ("instance", "error", "summary", "per_world")}
                                              for r in doc["instances"]]}
        except (OSError, ValueError, KeyError) as exc:
            return fail(f"cannot read {args.previous}: {exc}")
    write_text(args.out, markdown(ordered, meta))
    if args.json:
        write_text(args.json, json.dumps({"meta": meta, "instances": ordered}, indent=1) + "\n")
    runs = sum(r["summary"]["runs"] for r in ordered if not r["error"])
    solved = sum(r["summary"]["solved"] for r in ordered if not r["error"])
    errors = sum(1 for r in ordered if r["error"])
    print(f"clg.py: {solved}/{runs} runs solved over {len(ordered)} instance(s)"
          f"{f', {errors} instance(s) failed to run' if errors else ''}; {meta['total_seconds']:.1f} s; "
          f"report: {args.out}", file=sys.stderr)
    return EXIT_OK if solved == runs and not errors else EXIT_UNSOLVED


if __name__ == "__main__":
    sys.exit(main())
