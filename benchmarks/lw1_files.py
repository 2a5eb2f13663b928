"""Closed-loop runs of the bklva agent on LW1's own benchmark files, beside LW1's published numbers.

LW1 (Bonet & Geffner, AAAI 2014) reads its own encodings of the contingent benchmarks:
multi-valued state variables and sensing models. They are in the public repository
``bonetblai/cp2fsc-and-replanner``, branch ``pure-lw1``, folder ``benchmarks/lw1/`` (get
them with ``git clone -b pure-lw1 https://github.com/bonetblai/cp2fsc-and-replanner`` and
give ``--lw1-dir cp2fsc-and-replanner/benchmarks/lw1``); bklva does not bundle them. bklva
reads that dialect (``bklva.pddl.lw1``); this script runs the agent, with the Fast Downward
configuration ``bklva contingent`` uses, on every problem of such a folder against the hidden
worlds LW1 itself uses, and writes a page with one row per problem: whether bklva reads it
(else the reader's error, with file and line), solved runs (every run checked by the
independent replay), mean actions per run, and LW1's published mean for the same instance.

The folder's layout, as LW1's experiment scripts use it (``LAYOUT`` below):

- ``FAMILY/`` holds the family's domain files ``d*.pddl`` and one folder per problem,
  ``FAMILY/PROBLEM/`` with the problem file and ``h.pddl``, the hidden worlds LW1 runs;
- each family pairs one domain file with one problem file name (colorballs ``d2.pddl`` with
  ``p1.pddl``, rocksample ``d2.pddl`` with ``p2.pddl``, minesweeper ``d3.pddl`` with
  ``p3.pddl``, a wumpus ``pNNd`` folder ``d.pddl`` with ``p.pddl`` and a ``pNN-1f`` folder
  ``d2.pddl``, ...); a domain file inside the problem's folder is that problem's own;
- a family without problem folders (binary-search) has its problems ``p*.pddl`` beside the
  domain; a problem without ``h.pddl`` runs on ``--runs`` worlds sampled from its initial
  belief (10 by default, seed 0), and ``--runs N`` keeps the first N hidden worlds otherwise.

LW1's published per-world results are ``results.hpc/latest/data.csv`` of that folder (or
``results/lw1-published.csv``, or ``--published FILE``): ``plan.size`` is the number of
actions LW1 executed (-1 where it failed). LW1 senses as part of an action; so does bklva on
these files (its sensing actions for an action's models come with the action, at no action of
their own), so *actions* counts the same thing on both sides: actions of the source domain.

    python benchmarks/lw1_files.py --lw1-dir DIR [--only SUBSTRING] [--skip SUBSTRING] [--runs N] [--published FILE]
                                  [--before OLD.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from _page import add_force, check_partial, command_line, shown_path, shown_text
from clg import git_revision

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "lw1-files.md"
DEFAULT_JSON = REPO / "docs" / "data" / "lw1-files.json"
SAMPLED_RUNS = 10
SEED = 0
SOURCE = ("the public repository `bonetblai/cp2fsc-and-replanner`, branch `pure-lw1`, folder `benchmarks/lw1/` "
          "(`git clone -b pure-lw1 https://github.com/bonetblai/cp2fsc-and-replanner`); not bundled with bklva")
PUBLISHED = ("results.hpc/latest/data.csv", "results/lw1-published.csv")

# family -> (domain file, problem file), as LW1's experiment scripts pair them; a folder-name
# prefix rule for wumpus, whose two encodings share the family folder.
LAYOUT = {
    "binary-search": ("d.pddl", None),
    "clog": ("d2.pddl", "p.pddl"),
    "colorballs": ("d2.pddl", "p1.pddl"),
    "doors": ("d.pddl", "p.pddl"),
    "ebtcs": ("d2.pddl", "p.pddl"),
    "localize": ("d.pddl", "p.pddl"),
    "medpks": ("d.pddl", "p.pddl"),
    "minesweeper": ("d3.pddl", "p3.pddl"),
    "rocksample": ("d2.pddl", "p2.pddl"),
    "unix": ("d.pddl", "p.pddl"),
    "wumpus": ("d.pddl", "p.pddl"),
}
WUMPUS_1F = ("d2.pddl", "p.pddl")  # wumpus pNN-1f folders (one wumpus, LW1's d2 encoding)


def _pair(family: str, folder: Path) -> tuple[str, str | None]:
    if family == "wumpus" and folder.name.endswith("-1f"):
        return WUMPUS_1F
    return LAYOUT.get(family, ("d.pddl", "p.pddl"))


def find_problems(top: Path, only: str | None = None) -> list[dict]:
    """``{family, instance, name, domain, problem, hidden}`` for every problem under ``top``."""
    found = []
    for fam in sorted(x for x in top.iterdir() if x.is_dir() and not x.name.startswith((".", "results"))):
        folders = sorted(x for x in fam.iterdir() if x.is_dir())
        if not folders:  # problems beside the domain
            dname, _ = _pair(fam.name, fam)
            for p in sorted(fam.glob("p*.pddl")):
                found.append({"family": fam.name, "instance": p.stem, "name": f"{fam.name}/{p.stem}",
                              "domain": fam / dname, "problem": p, "hidden": None})
            continue
        for folder in folders:
            dname, pname = _pair(fam.name, folder)
            domain = folder / dname if (folder / dname).is_file() else fam / dname
            hidden = folder / "h.pddl"
            found.append({"family": fam.name, "instance": folder.name, "name": f"{fam.name}/{folder.name}",
                          "domain": domain, "problem": folder / (pname or "p.pddl"),
                          "hidden": hidden if hidden.is_file() else None})
    return [f for f in found if only is None or only in f["name"]]


def published(path: Path | None) -> dict[tuple[str, str], dict]:
    """LW1's published results per (family, instance): runs, solved, mean actions of the solved runs."""
    if path is None or not path.is_file():
        return {}
    out: dict[tuple[str, str], list[int]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            try:
                size = int(row["plan.size"])
            except (KeyError, ValueError):
                continue
            out.setdefault((row.get("family", ""), row.get("problem", "")), []).append(size)
    table = {}
    for key, sizes in out.items():
        solved = [s for s in sizes if s >= 0]
        table[key] = {"runs": len(sizes), "solved": len(solved),
                      "mean_actions": round(sum(solved) / len(solved), 3) if solved else None}
    return table


def run_problem(entry: dict, runs: int | None, read_only: bool = False) -> dict:
    """One problem's runs; the reader's or the planner's error is the row's error, never a crash."""
    from bklva.errors import BklvaError
    from bklva.evaluation.contingent import run_contingent, summarize
    from bklva.pddl.reader import _read, load_task, parse_hidden

    row = {"family": entry["family"], "instance": entry["instance"], "name": entry["name"],
           "domain": entry["domain"].name, "problem": entry["problem"].name, "error": None}
    start = time.perf_counter()
    try:
        task, _ = load_task(entry["domain"], entry["problem"])
        row["read_seconds"] = round(time.perf_counter() - start, 2)
        if entry["hidden"] is not None:
            worlds = parse_hidden(_read(entry["hidden"]), task.domain, task.problem, str(entry["hidden"]))
            task = replace(task, problem=replace(task.problem, hidden=worlds))
        n = len(task.problem.hidden)
        if read_only:
            row["skipped"] = f"read ({n} hidden worlds), not run (--skip)"
            return row
        row["worlds"] = f"{min(n, runs or n)} of {n} hidden" if runs and runs < n else (f"{n} hidden" if n else "sampled")
        records = run_contingent(task, runs=runs if (runs or n) else SAMPLED_RUNS, seed=SEED)
    except BklvaError as exc:
        row["error"] = shown_text(str(exc))
        return row
    s = summarize(records)
    row.update(s)
    row["verified"] = sum(r.verified == "ok" for r in records)
    row["unsolved"] = [{"world": r.world, "reason": r.reason} for r in records if not r.solved]
    solved = [r.executed for r in records if r.solved]
    row["mean_actions_solved"] = round(sum(solved) / len(solved), 3) if solved else None
    row["seconds"] = round(time.perf_counter() - start, 2)
    return row


def _cell(x, fmt="{:.2f}") -> str:
    return "-" if x is None else fmt.format(x)


def _read_before(path: Path) -> dict | None:
    """An earlier run's revision, command and rows (its data file), or an error line and exit 2."""
    from bklva.errors import BklvaError
    from bklva.outputs import read_json

    try:
        doc = read_json(path, "the --before data file")
    except BklvaError as exc:
        sys.exit(f"lw1_files.py: error: {exc}")
    if not isinstance(doc, dict) or not isinstance(doc.get("rows"), list):
        sys.exit(f"lw1_files.py: error: {path}: not this script's data file (no 'rows')")
    return {"revision": doc.get("revision"), "command": doc.get("command"), "rows": doc["rows"]}


def _short_row(r: dict | None) -> str:
    if r is None:
        return "- | - | - | -"
    if r.get("error"):
        return "not read | - | - | -"
    read = f"{r['read_seconds']:.2f}" if r.get("read_seconds") is not None else "-"
    if r.get("skipped"):
        return f"not run | - | {read} | -"
    return (f"{r['solved']}/{r['runs']} | {_cell(r.get('mean_actions_solved'))} | {read} | "
            f"{r['mean_planning_seconds']:.3f}")


def before_section(rows: list[dict], before: dict) -> list[str]:
    """The earlier run's rows beside the new ones (problem by problem)."""
    old = {r["name"]: r for r in before["rows"]}
    lines = ["", "## Before and after", "",
             f"Before: revision {before.get('revision') or 'unknown'} (`{before.get('command') or '?'}`); "
             "after: this page's run. Timings are of this machine, each run under its own load.", "",
             "| problem | solved before | actions before | read s before | plan s/run before "
             "| solved | actions | read s | plan s/run |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['name']} | {_short_row(old.get(r['name']))} | {_short_row(r)} |")
    return lines


def markdown(rows: list[dict], top: Path, pub_path: Path | None, argv: list[str], revision: str | None,
             before: dict | None = None) -> str:
    lines = [
        "# bklva on LW1's own benchmark files",
        "",
        f"Written by `benchmarks/lw1_files.py` on {datetime.now().strftime('%Y-%m-%d %H:%M')} "
        f"(bklva revision {revision or 'unknown'}; data in `docs/data/lw1-files.json`):",
        "",
        "```",
        command_line(argv),
        "```",
        "",
        f"Files: `{shown_path(top)}`, from {SOURCE}. Each problem is read with the domain file LW1's experiment "
        "scripts pair it with and run closed loop against the hidden worlds of its `h.pddl` (LW1's own), with Fast "
        "Downward as `bklva contingent` runs it; a run counts as solved only when the independent replay agrees. "
        "*Actions* are actions of the source domain executed per run (as LW1 counts them: what an action senses "
        "comes with it). *LW1* is the mean `plan.size` over LW1's solved runs of the same instance in its "
        f"published results (`{shown_path(pub_path) if pub_path else 'none given'}`), with solved/runs; "
        "'-' where LW1 publishes no number for the instance.",
        "",
        "| problem | files | worlds | solved | verified | actions | LW1 actions | LW1 solved | read s | plan s/run |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    errors, above = [], []
    for r in rows:
        pub = r.get("lw1") or {}
        lw1_cells = f"{_cell(pub.get('mean_actions'))} | " + (f"{pub['solved']}/{pub['runs']}" if pub else "-")
        files = f"{r['domain']}, {r['problem']}"
        if r["error"]:
            lines.append(f"| {r['name']} | {files} | - | not read | - | - | {lw1_cells} | - | - |")
            errors.append(f"- {r['name']}: {r['error']}")
            continue
        if r.get("skipped"):
            lines.append(f"| {r['name']} | {files} | {r['skipped']} | - | - | - | {lw1_cells} | {r['read_seconds']:.2f} | - |")
            continue
        lines.append(f"| {r['name']} | {files} | {r['worlds']} | {r['solved']}/{r['runs']} | {r['verified']}/{r['runs']} "
                     f"| {_cell(r['mean_actions_solved'])} | {lw1_cells} | {r['read_seconds']:.2f} "
                     f"| {r['mean_planning_seconds']:.3f} |")
        if pub.get("mean_actions") is not None and r["mean_actions_solved"] is not None \
                and r["mean_actions_solved"] > pub["mean_actions"]:
            above.append(f"- {r['name']}: {r['mean_actions_solved']:.2f} actions per run, LW1 {pub['mean_actions']:.2f}")
    if above:
        lines += ["", "## Where bklva takes more actions than LW1", "", *above]
    unsolved = [f"- {r['name']}: world {u['world']} (from 0, in `h.pddl`'s order): {u['reason']}"
                for r in rows for u in r.get("unsolved") or ()]
    if unsolved:
        lines += ["", "## Worlds not solved", "", *unsolved]
    if errors:
        lines += ["", "## Not read", "", *errors]
    if before is not None:
        lines += before_section(rows, before)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lw1-dir", metavar="DIR", type=Path, required=True,
                   help="LW1's benchmarks/lw1 folder (families as subfolders; see above)")
    p.add_argument("--only", metavar="SUBSTRING", help="only problems whose FAMILY/PROBLEM name contains it")
    p.add_argument("--skip", metavar="SUBSTRING", action="append", default=[],
                   help="read but do not run problems whose name contains it (repeatable)")
    p.add_argument("--runs", metavar="N", type=int, default=None, help="worlds per problem (default: every hidden "
                   f"world, else {SAMPLED_RUNS} sampled)")
    p.add_argument("--published", metavar="FILE", type=Path, default=None,
                   help="LW1's results CSV (default: " + " or ".join(f"DIR/{x}" for x in PUBLISHED) + ")")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT, help="the page to write")
    p.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON, help="the data file to write")
    p.add_argument("--before", metavar="FILE", type=Path, default=None,
                   help="an earlier run's data file (this script's --json): the page shows its rows beside the new ones")
    add_force(p)
    args = p.parse_args(argv)
    check_partial(p, args, [o for o, partial in (("--only", args.only is not None), ("--runs", args.runs is not None)) if partial], (DEFAULT_OUT, DEFAULT_JSON))  # quick looks stay out of docs
    if not args.lw1_dir.is_dir():
        print(f"lw1_files.py: error: {args.lw1_dir}: not a folder", file=sys.stderr)
        return 2
    if args.runs is not None and args.runs < 1:
        print("lw1_files.py: error: --runs must be at least 1", file=sys.stderr)
        return 2
    entries = find_problems(args.lw1_dir, args.only)
    if not entries:
        print(f"lw1_files.py: error: no problem found under {args.lw1_dir}", file=sys.stderr)
        return 2
    before = _read_before(args.before) if args.before is not None else None  # read before --json overwrites it
    pub_path = args.published or next((args.lw1_dir / x for x in PUBLISHED if (args.lw1_dir / x).is_file()), None)
    table = published(pub_path)
    rows = []
    for e in entries:
        row = run_problem(e, args.runs, read_only=any(x in e["name"] for x in args.skip))
        row["lw1"] = table.get((e["family"], e["instance"]))
        print(f"{row['name']}: " + (row["error"] or row.get("skipped") or f"{row['solved']}/{row['runs']} solved, "
                                    f"{_cell(row['mean_actions_solved'])} actions (LW1 "
                                    f"{_cell((row['lw1'] or {}).get('mean_actions'))})"), file=sys.stderr)
        rows.append(row)
    given = list(sys.argv[1:] if argv is None else argv)
    shown = [shown_path(x) if i and given[i - 1] in ("--lw1-dir", "--published") else x for i, x in enumerate(given)]
    command = ["benchmarks/lw1_files.py", *shown]
    revision = git_revision()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"command": command_line(command), "revision": revision,
                                     "lw1_dir": shown_path(args.lw1_dir),
                                     "published": shown_path(pub_path) if pub_path else None, "rows": rows,
                                     "before": before},
                                    indent=1, default=str) + "\n")
    args.out.write_text(markdown(rows, args.lw1_dir, pub_path, command, revision, before))
    print(f"wrote {shown_path(args.out)} and {shown_path(args.json)}", file=sys.stderr)
    return 0 if all(not r["error"] and (r.get("skipped") or r["solved"] == r["runs"]) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
