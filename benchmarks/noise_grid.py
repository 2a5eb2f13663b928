"""All the noise at once: the bklva agent under one noise specification per cell, through ``bklva eval``.

Each cell is one ``bklva eval --noise SPEC`` over the four robot tasks (default sizes,
rendering on, the oracle perceiver's answers, objects found by pointing through bklva's
scripted pointing server): pointing jitter, missed objects, false points, wrong answers and
the error models of ``bklva.perception.noise``. The page says per cell and task the success
rate, the successes whose final belief was wrong about a goal atom or held a phantom
(*lucky*, not counted as successes for the targets), SPL, looks, and why each failure failed.

    python benchmarks/noise_grid.py                         # 10 seeds per cell: docs/noise-grid.md
    python benchmarks/noise_grid.py --seeds 2 --out /tmp/grid.md --data /tmp/grid   # a quick look
    python benchmarks/noise_grid.py --from-results docs/data/evidence-noise         # the page again from its data

Each cell's ``bklva eval`` folder lies under ``--work`` (default: a temporary folder), so a
cell cut short resumes where it stopped when ``--work`` is given again.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TASKS = ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight")
# (name, noise specification, target success rate)
CELLS = (
    ("combined", "jitter=10,miss=0.1,false=1,wrong=0.1", 0.9),
    ("combined-sticky", "jitter=10,miss=0.1,false=1,wrong=0.1,sticky=0.1", 0.8),
)
DATA_DIR = "docs/data/evidence-noise"
BEFORE_DIR = "docs/data/evidence-noise-before"  # the grid as an earlier revision measured it (its meta.json says which)
PAGE = "docs/noise-grid.md"


def _revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.strip()
        return rev + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_cell(spec: str, seeds: int, workers: int, out: Path, methods: str) -> list[dict]:
    """One ``bklva eval`` (in a child process, so a crash of one cell is that cell's) and its rows."""
    cmd = [sys.executable, "-m", "bklva.cli", "eval", "--tasks", ",".join(TASKS), "--methods", methods,
           "--seeds", str(seeds), "--noise", spec, "--workers", str(workers), "--no-progress", "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run(cmd, check=True, env=env)
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line.strip()]


def summarize(rows: list[dict]) -> dict:
    """Per task: n, clean successes, lucky successes, SPL mean (clean successes only), looks, failures."""
    by: dict = collections.defaultdict(list)
    for r in rows:
        by[r["task"]].append(r)
    out = {}
    for task, rs in sorted(by.items()):
        clean = [r for r in rs if r["success"] and not r.get("lucky")]
        out[task] = {
            "n": len(rs), "clean": len(clean), "lucky": sum(1 for r in rs if r["success"] and r.get("lucky")),
            "spl": statistics.mean([(r.get("spl") or 0.0) if r in clean else 0.0 for r in rs]),
            "looks": statistics.mean([r.get("looks_again") or 0 for r in rs]),
            "failures": [(r["seed"], _why(r)) for r in sorted(rs, key=lambda r: r["seed"]) if r not in clean],
        }
    return out


def _why(r: dict) -> str:
    why = ("lucky: " + "; ".join(r.get("wrong_beliefs") or ["the final belief was wrong"])) if r["success"] else r["reason"]
    ids = r.get("identities") or {}
    if ids.get("names") and ids.get("right") is not None and ids["names"] > ids["right"]:
        # ``bklva.envs.names.identity_scores``: a name is right when it held one real object, first
        why += (f" ({ids['names'] - ids['right']} of its {ids['names']} object names not one real object each: "
                "phantoms, duplicates or switched identities)")
    return why


def _cause(why: str) -> str:
    """The kind of a failure, for the per-cell count."""
    if why.startswith("lucky"):
        return "lucky success: a goal atom believed wrong at the end"
    if "names nothing in the world" in why:
        return "illegal transition: an action on a name that names nothing in the world (a phantom)"
    if why.startswith("illegal transition"):
        return "illegal transition: a precondition false in the world"
    if "does not hold in the world" in why:
        return "believed the goal held; it does not hold in the world"
    return why.split(";")[0].split(" (")[0]


def _causes(summary: dict) -> list[str]:
    count: collections.Counter = collections.Counter()
    odd: collections.Counter = collections.Counter()
    for s in summary.values():
        for _, why in s["failures"]:
            count[_cause(why)] += 1
            odd[_cause(why)] += "not one real object" in why
    return [f"- {c}: {n}" + (f" ({odd[c]} of them with phantom, duplicate or switched object names)" if odd[c] else "")
            for c, n in count.most_common()]


def _before(cells: list[dict], before: Path) -> list[str]:
    """A section comparing each cell's success per task with the same cell in ``before`` (a data folder)."""
    if not (before / "meta.json").is_file():
        return []
    meta = json.loads((before / "meta.json").read_text())
    lines = ["## Before and after", "",
             f"Before: revision {meta['revision']} (`{meta['command']}`, {meta['date']}; data `{BEFORE_DIR}/`); "
             "after: this page's revision. Clean successes per task, the same seeds:", "",
             "| cell | task | before | after |", "|---|---|---:|---:|"]
    for c in cells:
        path = before / f"{c['name']}.jsonl"
        if not path.is_file():
            continue
        old = summarize(_rows(path))
        for task, s in c["summary"].items():
            o = old.get(task)
            was = f"{o['clean'] / o['n']:.0%} ({o['clean']}/{o['n']})" if o else "-"
            lines.append(f"| {c['name']} | {task} | {was} | {s['clean'] / s['n']:.0%} ({s['clean']}/{s['n']}) |")
    return lines + [""]


def page(cells: list[dict], meta: dict, before: Path | None = None) -> str:
    lines = ["# All the noise at once: the combined grid", "",
             f"Written by `{meta['command']}` on {meta['machine']}, {meta['date']}, revision {meta['revision']}, "
             f"wall time {meta['wall_minutes']:.0f} min with {meta['workers']} worker processes. "
             f"Data: `{DATA_DIR}/` (every episode's row; `python benchmarks/noise_grid.py --from-results {DATA_DIR}` "
             "writes this page again from it).", "",
             f"Each cell is one `bklva eval --tasks {','.join(TASKS)} --methods {meta['methods']} "
             f"--seeds {meta['seeds']} --noise SPEC`: the four tasks at their default sizes, seeds 0-{meta['seeds'] - 1}, "
             "rendering on; the bklva agent finds objects by pointing through bklva's scripted pointing server "
             "(jitter, misses, false points) and the oracle perceiver answers its questions (wrong answers, with "
             "the error models of `bklva.perception.noise`). The agent assumes the true rates (`--assume-wrong` "
             "defaults to the oracle's, the assumed stickiness to the oracle's) and needs `--confidence 0.95`.", "",
             "*success*: the task's goal holds in the world and bklva knows it, with no atom of the goal believed "
             "wrong in the final belief; *lucky*: successes whose final belief held a goal atom with the wrong value "
             "(a phantom's atoms are false in the world), not counted as successes here; SPL over all episodes "
             "(0 for a failure or a lucky success); *looks*: actions per episode spent looking again.", ""]
    for c in cells:
        lines += [f"## {c['name']}: `{c['spec']}` (target >= {c['target']:.0%} on every task)", "",
                  "| task | success | lucky | SPL | looks | target |", "|---|---:|---:|---:|---:|---|"]
        for task, s in c["summary"].items():
            rate = s["clean"] / s["n"]
            lines.append(f"| {task} | {rate:.0%} ({s['clean']}/{s['n']}) | {s['lucky']} | {s['spl']:.2f} | "
                         f"{s['looks']:.2f} | {'met' if rate >= c['target'] else 'missed'} |")
        causes = _causes(c["summary"])
        lines += ["", "Failures by kind:", "", *(causes or ["- none"]), "", "Each failure (seed: reason):", ""]
        any_fail = False
        for task, s in c["summary"].items():
            for seed, why in s["failures"]:
                lines.append(f"- {task} seed {seed}: {why}")
                any_fail = True
        if not any_fail:
            lines.append("- nothing failed")
        lines.append("")
    if len(cells) > 1:
        fails = [{(t, seed) for t, s in c["summary"].items() for seed, _ in s["failures"]} for c in cells]
        differ = sorted(fails[0] ^ fails[1])
        lines += [f"## Between the cells", "",
                  f"Episodes (task, seed) that fail in one of {cells[0]['name']} and {cells[1]['name']} only: "
                  + (", ".join(f"{t} {seed} ({cells[0]['name'] if (t, seed) in fails[0] else cells[1]['name']})"
                               for t, seed in differ) or "none")
                  + ". The sticky cell draws its other answers from another sequence, so a difference is not "
                    "always a sticky answer's doing; the episode records say which answers were sticky.", ""]
    lines += _before(cells, before) if before is not None else []
    lines += ["## Targets", ""]
    for c in cells:
        missed = [t for t, s in c["summary"].items() if s["clean"] / s["n"] < c["target"]]
        lines.append(f"- {c['name']} >= {c['target']:.0%} on every task: " +
                     ("met" if not missed else "missed on " + ", ".join(missed)))
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--methods", default="bklva", help="methods of each cell's bklva eval (default bklva)")
    ap.add_argument("--out", default=str(ROOT / PAGE), help=f"the page (default {PAGE})")
    ap.add_argument("--data", default=str(ROOT / DATA_DIR), help=f"the page's data folder (default {DATA_DIR})")
    ap.add_argument("--work", default=None, help="where each cell's bklva eval folder goes (default: a temporary folder)")
    ap.add_argument("--from-results", metavar="DIR", help="write the page from a data folder, running nothing")
    ap.add_argument("--before", default=str(ROOT / BEFORE_DIR),
                    help=f"a data folder of an earlier run to compare with (default {BEFORE_DIR})")
    args = ap.parse_args()
    if args.from_results:
        data = Path(args.from_results)
        meta = json.loads((data / "meta.json").read_text())
        cells = [dict(c, summary=summarize(_rows(data / f"{c['name']}.jsonl"))) for c in meta["cells"]]
        Path(args.out).write_text(page(cells, meta, Path(args.before)))
        return
    t0 = time.time()
    revision = _revision()  # before the run writes its own data files, which would read as changes
    data = Path(args.data)
    data.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bklva-noise-grid-") as tmp:
        work = Path(args.work or tmp)
        cells = []
        for name, spec, target in CELLS:
            rows = run_cell(spec, args.seeds, args.workers, work / name, args.methods)
            rows = [r for r in rows if r.get("method") == "bklva"]
            (data / f"{name}.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
            cells.append({"name": name, "spec": spec, "target": target, "summary": summarize(rows)})
            print(f"{name}: {len(rows)} episodes, {time.time() - t0:.0f} s so far", file=sys.stderr, flush=True)
    shown = []  # the command as rerun: --work (a scratch folder) changes nothing the page shows
    argv = iter(sys.argv[1:])
    for a in argv:
        if a == "--work":
            next(argv, None)
        elif not a.startswith("--work="):
            shown.append(a)
    meta = {"command": " ".join(["python benchmarks/noise_grid.py", *shown]), "revision": revision,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
                       f"Python {platform.python_version()}",
            "date": time.strftime("%Y-%m-%d", time.gmtime()), "wall_minutes": (time.time() - t0) / 60,
            "workers": args.workers, "seeds": args.seeds, "methods": args.methods,
            "cells": [{k: c[k] for k in ("name", "spec", "target")} for c in cells]}
    (data / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    Path(args.out).write_text(page(cells, meta, Path(args.before)))


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


if __name__ == "__main__":
    main()
