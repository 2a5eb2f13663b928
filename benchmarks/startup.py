"""Start-up time of a contingent problem: reading, grounding and the initial belief, separately.

Before the first action the agent reads the domain and problem, grounds them and builds its
initial belief (the worlds the initial clauses allow, ``bklva.belief.state.initial_belief``).
This script measures the three on instances written by ``benchmarks/generate.py``:

* by worlds: 10 x 10 wumpus worlds (100 cells) with 2 ... 8 hazard pairs, from 36 to
  1,679,616 possible worlds (the belief is enumerated up to 100,000 worlds, the default
  ``--max-worlds``; past that the worlds are only counted and the belief keeps known literals);
* by cells: wumpus worlds of 6 x 6 ... 40 x 40 cells with 4 hazard pairs (1,296 worlds), and
  doors worlds of 5 x 5 ... 11 x 11 (one door per wall row);

each in a fresh Python process, so that no cache or import is shared between instances.
``--before`` also measures the code of another revision (``714534b`` by default, the last
before the BDD-based worlds), checked out from git into a temporary folder; a measurement
that runs past ``--limit`` seconds is recorded as such. ``--solvers`` compares the ways of
counting the worlds that were considered (the old depth-first search, PySAT's and pycosat's
SAT solvers enumerating models, dd's BDDs), up to the belief's limit of 100,000 worlds + 1.

It writes ``docs/data/startup.json`` (with the code revision and the machine) and
``docs/startup.md``; ``--page-from`` writes the page again from a JSON file.

    python benchmarks/startup.py --before --solvers     # what docs/startup.md shows
    python benchmarks/startup.py --quick                # a few instances, no before column
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

from _page import command_line

sys.path.insert(0, str(Path(__file__).resolve().parent))
import generate  # noqa: E402  (the instance generator beside this script)
from clg import git_revision  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DEFAULT_JSON = REPO / "docs" / "data" / "startup.json"
DEFAULT_PAGE = REPO / "docs" / "startup.md"
BASE = "714534b"
DEFAULT_LIMIT = 120.0
LIMIT_WORLDS = 100_000  # the default --max-worlds
EXIT_OK, EXIT_USAGE = 0, 2

# One measurement, run in a fresh interpreter with the code under test first on sys.path.
CHILD = r"""
import json, sys, time
def say(**kw):
    print(json.dumps(kw), flush=True)
t0 = time.perf_counter()
from bklva.pddl.reader import load_task
from bklva.pddl.ground import ground
from bklva.belief.state import initial_belief
t1 = time.perf_counter()
say(**{"import": t1 - t0})
d = sys.argv[1]
task, _ = load_task(d + "/d.pddl", d + "/p.pddl", d + "/hidden.pddl")
t2 = time.perf_counter()
say(read=t2 - t1)
g = ground(task)
t3 = time.perf_counter()
say(ground=t3 - t2, actions=len(g.actions), uncertain=len(g.uncertain), clauses=len(g.clauses))
try:  # the BDD package, imported on the belief's first use: timed apart
    from bklva.belief.worlds import _bdd_module
    _bdd_module()
    t = time.perf_counter()
    say(bdd_import=t - t3)
    t3 = t
except ImportError:  # the code before the BDDs
    pass
b = initial_belief(g)
t4 = time.perf_counter()
say(belief=t4 - t3, kind=type(b).__name__, enumerated=len(b.worlds) if b.worlds is not None else None)
b2 = initial_belief(g)  # the check's belief: the same task again
say(again=time.perf_counter() - t4)
"""


def instances(quick: bool) -> list[dict]:
    """The instances measured: (axis, family, size, pairs)."""
    out = []
    for k in ((2, 4, 6, 8) if quick else range(2, 9)):
        out.append({"axis": "worlds", "family": "wumpus", "size": 10, "pairs": k})
    for n in ((6, 20) if quick else (6, 10, 20, 30, 40)):
        out.append({"axis": "cells", "family": "wumpus", "size": n, "pairs": 4})
    for n in (() if quick else (5, 7, 9, 11)):
        out.append({"axis": "cells", "family": "doors", "size": n, "pairs": None})
    return out


def write_instance(spec: dict, root: Path) -> Path:
    name = f"{spec['family']}-{spec['size']}" + (f"-{spec['pairs']}" if spec["pairs"] else "")
    folder = root / name
    args = [spec["family"], "--size", str(spec["size"]), "--hidden", "1", "--out", str(folder)]
    if spec["pairs"]:
        args += ["--pairs", str(spec["pairs"])]
    folder.mkdir(parents=True, exist_ok=True)
    for file, text in generate.build(generate.parse(args)).items():
        (folder / file).write_text(text)
    return folder


def measure(folder: Path, src: Path, limit: float) -> dict:
    """Read, ground and the initial belief of ``folder`` with the code under ``src``, in a fresh process.

    The phases are reported as they end, so a run stopped at ``limit`` keeps those it finished.
    """
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(folder)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        out_text, err_text = proc.communicate(timeout=limit)
        timed_out = False
    except subprocess.TimeoutExpired:
        proc.kill()
        out_text, err_text = proc.communicate()
        timed_out = True
    out: dict = {}
    for line in out_text.splitlines():
        try:
            out.update(json.loads(line))
        except ValueError:
            pass
    if timed_out:
        out.update(timed_out=True, limit=limit)
    elif proc.returncode != 0:
        out["error"] = (err_text.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}


def count_worlds(folder: Path) -> int:
    from bklva.belief.worlds import world_space
    from bklva.pddl.ground import ground
    from bklva.pddl.reader import load_task

    task, _ = load_task(folder / "d.pddl", folder / "p.pddl", folder / "hidden.pddl")
    g = ground(task)
    return world_space(g.uncertain, g.clauses).count


def base_tree(revision: str, into: Path) -> Path:
    """The ``src`` folder of ``revision``, from git (no checkout of this tree is touched)."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", revision, "src"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "src"


# --------------------------------------------------------------------------- solvers compared

SOLVER_CHILD = r"""
import json, sys, time
from bklva.pddl.reader import load_task
from bklva.pddl.ground import ground
d, how, limit = sys.argv[1], sys.argv[2], int(sys.argv[3])
task, _ = load_task(d + "/d.pddl", d + "/p.pddl", d + "/hidden.pddl")
g = ground(task)
atoms = list(g.uncertain)
idx = {a: i + 1 for i, a in enumerate(atoms)}
cnf = []
for c in g.clauses:
    lits = sorted({idx[l.atom] if l.positive else -idx[l.atom] for l in c.literals})
    cnf.append(lits)
    if c.kind == "oneof":
        cnf += [[-a, -b] for i, a in enumerate(lits) for b in lits[i + 1:]]
if how == "bdd":  # imports before the clock, for every way alike
    from bklva.belief.worlds import WorldSpace, _bdd_module
    _bdd_module()
elif how == "pycosat":
    import pycosat
elif how != "dfs":
    from pysat.solvers import Solver
t0 = time.perf_counter()
if how == "bdd":
    n = min(WorldSpace(atoms, g.clauses).count, limit + 1)
elif how == "dfs":
    sys.path.insert(0, sys.argv[4])
    from old_worlds import enumerate_worlds
    w = enumerate_worlds(atoms, g.clauses, limit)
    n = limit + 1 if w is None else len(w)
elif how == "pycosat":
    n = 0
    for _ in pycosat.itersolve(cnf, vars=len(atoms)):
        n += 1
        if n > limit:
            break
else:
    n = 0
    with Solver(name=how, bootstrap_with=cnf) as s:
        for _ in s.enum_models():
            n += 1
            if n > limit:
                break
print(json.dumps({"counted": n, "seconds": round(time.perf_counter() - t0, 3)}))
"""
SOLVERS = ("bdd", "dfs", "minisat22", "cadical153", "pycosat")
SOLVER_LIMIT = 30.0  # seconds per solver and instance


def compare_solvers(folders: list[tuple[str, Path]], base_src: Path | None, limit: float) -> list[dict]:
    rows = []
    old = None
    if base_src is not None:  # the old search, as a module of its own
        old = base_src.parent / "old"
        old.mkdir(exist_ok=True)
        shutil.copy(base_src / "bklva" / "belief" / "worlds.py", old / "old_worlds.py")
    for name, folder in folders:
        row = {"instance": name, "worlds": count_worlds(folder)}
        for how in SOLVERS:
            if how == "dfs" and old is None:
                continue
            args = [sys.executable, "-c", SOLVER_CHILD, str(folder), how, str(LIMIT_WORLDS), str(old or "")]
            try:
                proc = subprocess.run(args, capture_output=True, text=True, timeout=limit,
                                      env={**os.environ, "PYTHONPATH": str(REPO / "src")})
                row[how] = (json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0
                            else {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]})
            except subprocess.TimeoutExpired:
                row[how] = {"timed_out": True, "limit": limit}
        rows.append(row)
        print(f"solvers {name}: " + ", ".join(f"{k} {v}" for k, v in row.items() if k in SOLVERS), file=sys.stderr)
    return rows


# --------------------------------------------------------------------------- the whole command

def end_to_end(folder: Path, src: Path, limit: float) -> dict:
    """``bklva contingent D P --hidden H --max-steps 1``: wall seconds of the whole command (one plan)."""
    cmd = [sys.executable, "-m", "bklva.cli", "contingent", str(folder / "d.pddl"), str(folder / "p.pddl"),
           "--hidden", str(folder / "hidden.pddl"), "--max-steps", "1"]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=limit,
                              env={**os.environ, "PYTHONPATH": str(src)})
    except subprocess.TimeoutExpired:
        return {"timed_out": True, "limit": limit}
    return {"seconds": round(time.perf_counter() - start, 2), "exit": proc.returncode}


# --------------------------------------------------------------------------- the page

def _s(m: dict | None, key: str) -> str:
    """A phase's seconds; where the run was stopped before it ended, the limit it ran past."""
    if not m:
        return "–"
    if key in m:
        return f"{m[key]:.2f}"
    if m.get("timed_out"):
        return f"> {m['limit']:g} (stopped)"
    return "error" if m.get("error") else "–"


def _total(m: dict | None) -> dict | None:
    if not m or not all(k in m for k in ("read", "ground", "belief")):
        return m
    return {"total": m["read"] + m["ground"] + m.get("bdd_import", 0.0) + m["belief"]}


def page(data: dict, command: str) -> str:
    meta = data["meta"]
    before = meta.get("before")
    lines = ["# Start-up time: reading, grounding and the initial belief", "",
             "Before its first action a contingent agent reads the domain and problem, grounds them and builds",
             "its initial belief: the worlds the initial clauses allow. The worlds are counted and enumerated by",
             "binary decision diagrams (`dd`, with CUDD), one per group of atoms the clauses tie together, once",
             "per problem: the agent and the independent check share them. Up to 100,000 worlds (the default",
             "`--max-worlds`) the belief holds every world; past that they are only counted, and the belief keeps",
             "known literals (or, where each group is small enough, one world set per group).", "",
             f"- Command: `{command}`",
             f"- Date: {meta['date']}; code: bklva {meta['revision']}"
             + (f"; before: bklva {before} (the depth-first search of the worlds)" if before else ""),
             f"- Machine: {meta['machine']}; load average at the start {meta['load']} "
             "(the machine is shared: seconds are noisy)",
             f"- Each instance in a fresh Python process; seconds per phase; a run past {meta['limit']:g} s "
             "is stopped and its unfinished phases shown as stopped. Start-up: read + ground + the import of "
             "the BDD package (`dd`, on the belief's first use; the code before had none) + belief.", ""]
    head = "| instance | cells | worlds | belief | read s | ground s | dd import s | belief s | start-up s |"
    rule = "|---|---:|---:|---|---:|---:|---:|---:|---:|"
    if before:
        head += " before: belief s | before: start-up s |"
        rule += "---:|---:|"
    for axis, title in (("worlds", "## By number of worlds (10 x 10 wumpus worlds, 100 cells)"),
                        ("cells", "## By number of cells")):
        lines += [title, "", head, rule]
        for r in (r for r in data["rows"] if r["axis"] == axis):
            a, b = r["after"], r.get("before")
            kind = a.get("kind", "–") + (f" ({a['enumerated']:,} worlds)" if a.get("enumerated") else "")
            row = (f"| {r['instance']} | {r['cells']} | {r['worlds']:,} | {kind} | {_s(a, 'read')} | {_s(a, 'ground')} "
                   f"| {_s(a, 'bdd_import')} | {_s(a, 'belief')} | {_s(_total(a), 'total')} |")
            if before:
                row += f" {_s(b, 'belief')} | {_s(_total(b), 'total')} |"
            lines.append(row)
        lines.append("")
    again = [r["after"]["again"] for r in data["rows"] if "again" in r["after"]]
    imports = [r["after"]["import"] for r in data["rows"] if "import" in r["after"]]
    if again:
        lines += [f"The check's belief (the second `initial_belief` of the same task) took at most {max(again):.3f} s: "
                  "it is the agent's, kept. Importing bklva's reader, grounder and belief took "
                  f"{min(imports):.2f} ... {max(imports):.2f} s, not counted above.", ""]
    e2e = data.get("end_to_end")
    if e2e:
        lines += ["## The whole command", "",
                  f"`bklva contingent d.pddl p.pddl --hidden hidden.pddl --max-steps 1` on {e2e['instance']} "
                  "(start-up, one planner call, one action): "
                  f"{_s(e2e['after'], 'seconds')} s" + (f"; before: {_s(e2e.get('before'), 'seconds')} s" if before else "")
                  + ".", ""]
    if data.get("solvers"):
        lines += ["## Counting the worlds: the ways considered", "",
                  f"Seconds to count the worlds up to the belief's limit ({LIMIT_WORLDS:,} + 1; each way stopped at "
                  f"{min(meta['limit'], SOLVER_LIMIT):g} s), after reading and "
                  "grounding: the BDDs (`bdd`, what bklva uses), the old depth-first search (`dfs`), and SAT solvers "
                  "enumerating models with blocking clauses (PySAT's MiniSat 2.2 and CaDiCaL 1.5.3, pycosat). A SAT "
                  "solver finds one model per call, so a count of N worlds costs N calls; a BDD counts without "
                  "enumerating.", "",
                  "| instance | worlds | " + " | ".join(SOLVERS) + " |", "|---|---:|" + "---:|" * len(SOLVERS)]
        for r in data["solvers"]:
            lines.append(f"| {r['instance']} | {r['worlds']:,} | " + " | ".join(_s(r.get(h), "seconds") for h in SOLVERS) + " |")
        lines.append("")
    lines += ["Regenerate: the command above (it writes `docs/data/startup.json` and this page); "
              "`python benchmarks/startup.py --page-from docs/data/startup.json` writes the page again from the data.", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- command line

def parse(argv) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Measure start-up time (read, ground, initial belief) on generated CLG instances.")
    p.add_argument("--before", nargs="?", const=BASE, default=None, metavar="REV",
                   help=f"also measure the code of git revision REV (default {BASE})")
    p.add_argument("--solvers", action="store_true", help="also compare BDD, depth-first search and SAT solvers")
    p.add_argument("--quick", action="store_true", help="a few instances only")
    p.add_argument("--limit", type=float, default=DEFAULT_LIMIT, metavar="SEC",
                   help=f"seconds one measurement may run (default {DEFAULT_LIMIT:g})")
    p.add_argument("--json", type=Path, default=DEFAULT_JSON, metavar="FILE")
    p.add_argument("--out", type=Path, default=DEFAULT_PAGE, metavar="FILE", help="markdown page to write")
    p.add_argument("--page-from", type=Path, default=None, metavar="FILE", help="write the page from this JSON (no runs)")
    args = p.parse_args(argv)
    if args.limit <= 0:
        p.error("--limit must be positive")
    return args


def run(args, root: Path) -> dict:
    from bklva.evaluation.contingent import machine

    base_src = base_tree(args.before, root) if args.before else None
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    rows, folders = [], []
    for spec in instances(args.quick):
        folder = write_instance(spec, root / "instances")
        row = {**spec, "instance": folder.name, "cells": spec["size"] ** 2, "worlds": count_worlds(folder),
               "after": measure(folder, REPO / "src", args.limit)}
        if base_src is not None:
            row["before"] = measure(folder, base_src, args.limit)
        rows.append(row)
        folders.append((folder.name, folder))
        print(f"{folder.name}: {row['worlds']} worlds, after {row['after']}, before {row.get('before')}", file=sys.stderr)
    data = {"meta": {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "revision": git_revision(),
                     "before": args.before, "machine": machine(), "load": round(load, 2) if load is not None else None,
                     "limit": args.limit, "python": sys.version.split()[0]},
            "rows": rows}
    big = next((f for name, f in folders if name == "wumpus-10-8"), None)
    if big is not None:
        data["end_to_end"] = {"instance": "wumpus-10-8 (10 x 10, 8 pairs)", "after": end_to_end(big, REPO / "src", args.limit)}
        if base_src is not None:
            data["end_to_end"]["before"] = end_to_end(big, base_src, args.limit)
        print(f"end to end: {data['end_to_end']}", file=sys.stderr)
    if args.solvers:
        picked = list({n: f for n, f in folders if n in ("wumpus-10-4", "wumpus-10-6", "wumpus-10-8")}.items())
        data["solvers"] = compare_solvers(picked, base_src, min(args.limit, SOLVER_LIMIT))
    return data


def main(argv=None) -> int:
    args = parse(argv)
    command = command_line()
    if args.page_from is not None:
        try:
            data = json.loads(args.page_from.read_text())
        except (OSError, ValueError) as exc:
            print(f"startup.py: cannot read {args.page_from}: {exc}", file=sys.stderr)
            return EXIT_USAGE
        command = data["meta"].get("command", command)
    else:
        with tempfile.TemporaryDirectory(prefix="bklva-startup-") as tmp:
            data = run(args, Path(tmp))
        data["meta"]["command"] = command
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(data, indent=1) + "\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page(data, command))
    print(args.out)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
