"""Closed-loop runs of the bklva agent on a folder of problems in LW1's dialect.

LW1 (Bonet & Geffner, AAAI 2014) reads its own encodings of the contingent benchmarks:
multi-valued state variables and sensing models (the public repository
``bonetblai/cp2fsc-and-replanner``, folder ``benchmarks/lw1/``). bklva reads that
dialect too (``bklva.pddl.lw1``); this script runs the agent on a copy of such files
that the user has, with the Fast Downward configuration ``bklva contingent`` uses, and
writes a page with one row per problem: whether bklva reads it (else the reader's
error, with file and line), runs and solved runs (every run checked by the
independent replay), mean executed actions, physical actions (all but sensing),
sensing actions, planner calls and planning seconds per run.

Where the files are found, under ``--lw1-dir DIR``:

- a folder holding ``p.pddl`` is a problem; its domain is the nearest ``d.pddl`` in
  that folder or one above it (up to DIR); its hidden worlds are the ``(:hidden ...)``
  forms of ``hidden.pddl`` beside it, else those in the problem;
- a file ``p*.pddl`` (other than ``p.pddl``) beside a ``d.pddl`` is a problem too; its
  hidden worlds are those of the ``h*.pddl`` / ``hidden*.pddl`` files beside it whose
  ``(problem NAME)`` is the problem's name;
- a problem without hidden worlds runs on ``--runs`` worlds sampled from its initial
  belief (10 by default, seed 0); with hidden worlds, ``--runs N`` keeps the first N.

The files themselves are not part of bklva; the page says where they came from.

    python benchmarks/lw1_files.py --lw1-dir DIR [--only SUBSTRING] [--runs N] [--out FILE]
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from _page import add_force, check_partial, command_line, shown_path, shown_text

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "lw1-files.md"
SAMPLED_RUNS = 10
SEED = 0
SOURCE = ("the public repository `bonetblai/cp2fsc-and-replanner` (folder `benchmarks/lw1/`, and "
          "`benchmarks/clg/CLG/*/multivalued-variables/`), copied by the user; not bundled with bklva")
_NAME = re.compile(r"\(\s*define\s*\(\s*problem\s+([^\s()]+)", re.IGNORECASE)


def _problem_name(path: Path) -> str | None:
    try:
        m = _NAME.search(path.read_text(encoding="utf-8", errors="replace"))
    except OSError:
        return None
    return m.group(1).lower() if m else None


def _domain_for(folder: Path, top: Path) -> Path | None:
    while True:
        if (folder / "d.pddl").is_file():
            return folder / "d.pddl"
        if folder == top or folder.parent == folder:
            return None
        folder = folder.parent


def find_problems(top: Path, only: str | None = None) -> list[dict]:
    """``{name, domain, problem, hidden: [files]}`` for every problem under ``top`` (see the module text)."""
    found = []
    for p in sorted(top.rglob("p.pddl")):
        hidden = p.parent / "hidden.pddl"
        found.append({"name": str(p.parent.relative_to(top)), "domain": _domain_for(p.parent, top), "problem": p,
                      "hidden": [hidden] if hidden.is_file() else []})
    for d in sorted(top.rglob("d.pddl")):
        for p in sorted(d.parent.glob("p*.pddl")):
            if p.name == "p.pddl":
                continue
            name = _problem_name(p)
            hidden = [h for h in sorted(d.parent.glob("h*.pddl")) if name and _problem_name(h) == name]
            found.append({"name": str(p.relative_to(top).with_suffix("")), "domain": d, "problem": p,
                          "hidden": hidden})
    return [f for f in found if only is None or only in f["name"]]


def run_problem(entry: dict, runs: int | None) -> dict:
    """One problem's runs; the reader's or the planner's error is the row's error, never a crash."""
    from bklva.errors import BklvaError
    from bklva.evaluation.contingent import run_contingent, summarize
    from bklva.pddl.reader import _read, load_task, parse_hidden

    row = {"name": entry["name"], "error": None}
    start = time.perf_counter()
    try:
        if entry["domain"] is None:
            raise BklvaError("no d.pddl in its folder or above it", path=str(entry["problem"]))
        task, _ = load_task(entry["domain"], entry["problem"])
        worlds = []
        for h in entry["hidden"]:
            worlds.extend(parse_hidden(_read(h), task.domain, task.problem, str(h)))
        if worlds:
            task = replace(task, problem=replace(task.problem, hidden=tuple(worlds)))
        row["worlds"] = "sampled" if not task.problem.hidden else f"{len(task.problem.hidden)} hidden"
        records = run_contingent(task, runs=runs if (runs or task.problem.hidden) else SAMPLED_RUNS, seed=SEED)
    except BklvaError as exc:
        row["error"] = shown_text(str(exc))
        return row
    s = summarize(records)
    row.update(s)
    row["verified"] = sum(r.verified == "ok" for r in records)
    row["mean_physical"] = round(s["mean_executed"] - s["mean_sensing"], 4) if records else 0.0
    row["seconds"] = round(time.perf_counter() - start, 2)
    return row


def markdown(rows: list[dict], top: Path, argv: list[str] | None) -> str:
    lines = [
        "# bklva on files in LW1's dialect",
        "",
        f"Written by `benchmarks/lw1_files.py` on {datetime.now().strftime('%Y-%m-%d %H:%M')}:",
        "",
        "```",
        command_line(argv),
        "```",
        "",
        f"Files: `{shown_path(top)}`, from {SOURCE}. Each problem is read by bklva's reader for LW1's "
        "dialect (`bklva.pddl.lw1`: state variables as `oneof` clauses, each sensed atom as a sensing action of its "
        "own) and run closed loop with Fast Downward as `bklva contingent` runs it; a run counts as solved only when "
        "the independent replay agrees. *Physical* actions are all executed actions but sensing, the count to set "
        "beside LW1's, which senses as a side effect of its actions. A problem bklva does not read gives the "
        "reader's error (file and line) instead of numbers.",
        "",
        "| problem | worlds | solved | verified | actions | physical | sensing | calls | plan s/run |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    errors = []
    for r in rows:
        if r["error"]:
            lines.append(f"| {r['name']} | - | not read | - | - | - | - | - | - |")
            errors.append(f"- {r['name']}: {r['error']}")
            continue
        lines.append(f"| {r['name']} | {r['worlds']} | {r['solved']}/{r['runs']} | {r['verified']}/{r['runs']} | "
                     f"{r['mean_executed']:.2f} | {r['mean_physical']:.2f} | {r['mean_sensing']:.2f} | "
                     f"{r['mean_planner_calls']:.2f} | {r['mean_planning_seconds']:.3f} |")
    if errors:
        lines += ["", "## Not read", "", *errors]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lw1-dir", metavar="DIR", type=Path, required=True, help="a folder of LW1 encodings (see above)")
    p.add_argument("--only", metavar="SUBSTRING", help="only problems whose name contains it")
    p.add_argument("--runs", metavar="N", type=int, default=None, help="worlds per problem (default: every hidden "
                   f"world, else {SAMPLED_RUNS} sampled)")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT, help="the page to write")
    add_force(p)
    args = p.parse_args(argv)
    check_partial(p, args, [o for o, partial in (("--only", args.only is not None), ("--runs", args.runs is not None)) if partial], (DEFAULT_OUT,))  # quick looks stay out of docs
    if not args.lw1_dir.is_dir():
        print(f"lw1_files.py: error: {args.lw1_dir}: not a folder", file=sys.stderr)
        return 2
    entries = find_problems(args.lw1_dir, args.only)
    if not entries:
        print(f"lw1_files.py: error: no problem found under {args.lw1_dir}", file=sys.stderr)
        return 2
    rows = []
    for e in entries:
        row = run_problem(e, args.runs)
        print(f"{row['name']}: " + (row["error"] or f"{row['solved']}/{row['runs']} solved"), file=sys.stderr)
        rows.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    given = list(sys.argv[1:] if argv is None else argv)
    shown = [shown_path(x) if i and given[i - 1] == "--lw1-dir" else x for i, x in enumerate(given)]
    args.out.write_text(markdown(rows, args.lw1_dir, ["benchmarks/lw1_files.py", *shown]))
    print(f"wrote {shown_path(args.out)}", file=sys.stderr)
    return 0 if all(not r["error"] and r["solved"] == r["runs"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
