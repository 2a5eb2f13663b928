"""The evidence belief against the vote-majority belief it replaced: success, SPL, looks, luck.

Runs the four robot tasks (default sizes, rendering on) over seeds and the oracle's
wrong-answer rates, once with the code of a baseline revision (the belief that took the
majority of the answers as knowledge) and once with the working tree, in the same run on
the same machine, and writes ``docs/evidence.md`` and ``docs/images/noise-evidence.png``.
The optimum of each (task, seed) is computed once, by the working tree's planner, and both
sides' SPL use it. Misspecified rows: the true rate 0.1 with the agent told 0.05 and 0.2.

    python benchmarks/evidence.py                       # 20 seeds, baseline bd7a930
    python benchmarks/evidence.py --seeds 3 --out /tmp/ev.md --plot /tmp/ev.png   # a quick look
    python benchmarks/evidence.py --keep runs/evidence        # keep the episode rows, then
    python benchmarks/evidence.py --from-results runs/evidence   # rewrite the page from them

The baseline is checked out with ``git worktree`` into a temporary folder and imported from
there, so the repository must have its history (a full clone).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TASKS = ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight")
RATES = (0.0, 0.05, 0.1, 0.2, 0.3)
MISSPECIFIED = ((0.1, 0.05), (0.1, 0.2))  # (true rate, assumed rate)
BASELINE = "bd7a930"


# -- one episode (runs inside whichever bklva the worker imported) --------------------------


def _episode(job: tuple) -> dict:
    task, seed, wrong, assumed = job
    try:
        from bklva.app.episode import run_task
    except ImportError:  # a baseline from before bklva.app
        from bklva.evaluation.episode import run_task
    from bklva.perception.oracle import NoiseModel

    kw = {}
    if "assume_wrong" in inspect.signature(run_task).parameters and assumed is not None:
        kw["assume_wrong"] = assumed
    t0 = time.perf_counter()
    r = run_task(task, seed=seed, noise=NoiseModel(wrong=wrong, seed=seed), render=True, compute_optimal=False, **kw)
    steps = r.episode.steps
    return {"task": task, "seed": seed, "wrong": wrong, "assumed": assumed, "success": r.success, "reason": r.reason,
            "executed": r.executed, "looks_again": sum(1 for s in steps if getattr(s, "look_again", False)),
            "lucky": bool(getattr(r, "lucky", False)), "belief_agrees": getattr(r, "belief_agrees", None),
            "seconds": round(time.perf_counter() - t0, 3)}


def _optimum(job: tuple) -> tuple:
    task, seed = job
    from bklva.evaluation.metrics import optimal_length
    from bklva.tasks import make_world

    return task, seed, optimal_length(make_world(task, seed, None))


def worker_main(args) -> None:
    jobs = json.loads(Path(args.jobs).read_text())
    fn = _optimum if args.worker == "optimum" else _episode
    with ProcessPoolExecutor(args.workers) as pool, open(args.results, "w", encoding="utf-8") as fh:
        for row in pool.map(fn, [tuple(j) for j in jobs], chunksize=1):
            fh.write(json.dumps(row) + "\n")
            fh.flush()


# -- the driver -----------------------------------------------------------------------------


def _run_side(name: str, src: Path, jobs: list, workers: int, tmp: Path) -> list:
    jobs_path, results = tmp / f"{name}-jobs.json", tmp / f"{name}.jsonl"
    jobs_path.write_text(json.dumps(jobs))
    env = dict(os.environ, PYTHONPATH=str(src))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", "optimum" if name == "optimum" else "episode",
                    "--jobs", str(jobs_path), "--results", str(results), "--workers", str(workers)],
                   check=True, env=env, cwd=tmp)
    print(f"{name}: {len(jobs)} jobs in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return [json.loads(line) for line in results.read_text().splitlines() if line.strip()]


def _read(path: Path) -> list:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _cells(rows: list, optimum: dict) -> dict:
    out: dict = {}
    for r in rows:
        out.setdefault((r["task"], r["wrong"], r["assumed"]), []).append(r)
    cells = {}
    for k, rs in out.items():
        spls = []
        for r in rs:
            opt = optimum.get((r["task"], r["seed"]))
            spls.append(opt / max(r["executed"], opt, 1) if r["success"] and opt else 0.0)
        cells[k] = {"n": len(rs), "success": sum(r["success"] for r in rs) / len(rs), "spl": statistics.mean(spls),
                    "looks": statistics.mean(r["looks_again"] for r in rs), "lucky": sum(r["lucky"] for r in rs),
                    "fail": sorted({r["reason"].split(";")[0][:60] for r in rs if not r["success"]})}
    return cells


DATA_DIR = "docs/data/evidence"  # the page's data: optimum/before/after .jsonl and meta.json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--baseline", default=BASELINE, help="git revision of the 'before' code (default %(default)s)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "docs" / "evidence.md"))
    ap.add_argument("--plot", default=str(ROOT / "docs" / "images" / "noise-evidence.png"))
    ap.add_argument("--from-results", metavar="DIR",
                    help="write the page from an earlier run's optimum/before/after .jsonl files in DIR (--keep)")
    ap.add_argument("--keep", metavar="DIR", default=str(ROOT / DATA_DIR),
                    help="keep this run's .jsonl results in DIR (default %(default)s, the page's data)")
    ap.add_argument("--worker", choices=("episode", "optimum"), help=argparse.SUPPRESS)
    ap.add_argument("--jobs", help=argparse.SUPPRESS)
    ap.add_argument("--results", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker_main(args)
        return
    if args.from_results:
        d = Path(args.from_results)
        meta = json.loads((d / "meta.json").read_text())
        optimum = {(t, s): o for t, s, o in _read(d / "optimum.jsonl")}
        write_page(Path(args.out), Path(args.plot), _cells(_read(d / "before.jsonl"), optimum),
                   _cells(_read(d / "after.jsonl"), optimum), argparse.Namespace(**{**vars(args), **meta["args"]}),
                   meta["wall"], meta["head"], optimum)
        return
    t_start = time.perf_counter()
    seeds = range(args.seeds)
    with tempfile.TemporaryDirectory(prefix="bklva-evidence-") as tmpdir:
        tmp = Path(tmpdir)
        base = tmp / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), args.baseline],
                       check=True, capture_output=True)
        try:
            optimum_rows = _run_side("optimum", ROOT / "src", [(t, s) for t in TASKS for s in seeds], args.workers, tmp)
            optimum = {(t, s): o for t, s, o in optimum_rows}
            before = _run_side("before", base / "src", [(t, s, w, None) for t in TASKS for w in RATES for s in seeds],
                               args.workers, tmp)
            after_jobs = [(t, s, w, None) for t in TASKS for w in RATES for s in seeds]
            after_jobs += [(t, s, w, q) for t in TASKS for w, q in MISSPECIFIED for s in seeds]
            after = _run_side("after", ROOT / "src", after_jobs, args.workers, tmp)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], capture_output=True)
        wall = time.perf_counter() - t_start
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "src"], capture_output=True,
                               text=True).stdout.strip()
        if args.keep:
            keep = Path(args.keep)
            keep.mkdir(parents=True, exist_ok=True)
            for name in ("optimum", "before", "after"):
                (keep / f"{name}.jsonl").write_text((tmp / f"{name}.jsonl").read_text())
            (keep / "meta.json").write_text(json.dumps({"wall": wall, "head": head + ("+uncommitted" if dirty else ""),
                                                        "args": {"seeds": args.seeds, "baseline": args.baseline,
                                                                 "workers": args.workers}}))
    write_page(Path(args.out), Path(args.plot), _cells(before, optimum), _cells(after, optimum), args, wall,
               head + ("+uncommitted" if dirty else ""), optimum)


def write_page(out: Path, plot_path: Path, before: dict, after: dict, args, wall: float, head: str, optimum: dict) -> None:
    n_unknown_opt = sum(1 for v in optimum.values() if v is None)
    machine = f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"
    L = ["# The evidence belief: looking again where the goal needs it", "",
         f"Written by `python benchmarks/evidence.py --seeds {args.seeds}` on {machine}, "
         f"{time.strftime('%Y-%m-%d')}, wall time {wall / 60:.0f} min with {args.workers} worker processes; "
         f"before = revision {args.baseline} (the belief took the majority of the answers as knowledge), "
         f"after = {head} (the evidence belief). Both sides ran in the same run on the same machine. "
         f"Data: `{DATA_DIR}/` (every episode's row and the optima; `python benchmarks/evidence.py --from-results "
         f"{DATA_DIR}` writes this page again from it).", "",
         f"Four tasks at their default sizes, seeds 0-{args.seeds - 1}, rendering on, the oracle perceiver flipping each "
         "answer with the given probability (seeded per episode). A success needs the task's goal to hold in the hidden "
         "world and bklva to know it does. SPL = optimum / executed for a success, 0 for a failure; the optimum of each "
         f"(task, seed) is planned once with the hidden world known ({n_unknown_opt} optima unknown). After the change the "
         "agent assumes the true rate (`--assume-wrong` defaults to `--noise-wrong` for the oracle) and needs "
         "`--confidence 0.95`.", "",
         "Columns per cell: success rate / mean SPL, then *looks*: the mean number of actions per episode spent looking "
         "again at something already observed, and *lucky*: successes whose final belief held some atom of the goal with "
         "the wrong value (the goal held in the world by chance - a wrong \"full\" made the agent skip a cup that was "
         "full anyway, say). The baseline does not record looks or luck (`-`).", "",
         "A look again is the planner's choice: an atom below the threshold stays unknown, and the K-translation plans "
         "a sensing action for it where the goal or a precondition needs it (the content observations, the scale, or "
         "the domain's Observe* looks at a visual fact, which turn the body camera to the object). In the simulated "
         "scenes each look is a fresh render and a fresh, independently noisy answer; the oracle answers a fact once "
         "per camera view that shows it. In a RISE dataset, which holds one set of images per state, a second look "
         "shows the same images again: what that is worth is the belief's fusion per view (below).", ""]
    L += ["| task | wrong rate | before: success / SPL | after: success / SPL | after: looks | after: lucky |",
          "|---|---:|---:|---:|---:|---:|"]
    for t in TASKS:
        for w in RATES:
            b, a = before.get((t, w, None)), after.get((t, w, None))
            L.append(f"| {t} | {w:g} | {_sr(b)} | {_sr(a)} | {a['looks']:.2f} | {a['lucky']} |" if a else f"| {t} | {w:g} | {_sr(b)} | - | - | - |")
    L += ["", "## Misspecified error rate", "",
          "The true rate 0.1, the agent told another (`--assume-wrong`):", "",
          "| task | assumed | success / SPL | looks | lucky |", "|---|---:|---:|---:|---:|"]
    for t in TASKS:
        for w, q in ((0.1, None),) + MISSPECIFIED:
            a = after.get((t, w, q))
            if a:
                L.append(f"| {t} | {q if q is not None else 0.1:g} | {_sr(a)} | {a['looks']:.2f} | {a['lucky']} |")
    L += ["", "## Targets", ""]
    L += _targets(after)
    L += ["", "What the SPL column costs, and why: at a wrong-answer rate q = 0.1 and confidence 0.95 one answer "
          "(P = 0.9) is not knowledge, so every fact only an observation reveals (what a cup holds, what the scale "
          "says) needs two agreeing looks, and a third where the two disagree (18% of the time); the optimum counts "
          "one. The looks column is that cost. A fact the cameras show outright is asked at every step, once per "
          "camera that sees it, so it usually becomes known without a look. At q = 0.05 one answer reaches exactly "
          "P = 0.95 and counts as knowledge, as it did before: that column behaves like the old belief, luck "
          "included; a higher `--confidence` asks for a second look there too."]
    L += ["", INDEPENDENCE]
    fails = {}
    for (t, w, q), a in after.items():
        for f in a["fail"]:
            fails.setdefault(f, []).append(f"{t}@{w:g}" + (f"/{q:g}" if q is not None else ""))
    if fails:
        L += ["", "Why the evidence belief's failures failed (cells where it happened):", ""]
        L += [f"- {f}: {', '.join(sorted(set(c)))}" for f, c in sorted(fails.items())]
    L += ["", f"![success and SPL against the wrong-answer rate, before and after]({os.path.relpath(plot_path, out.parent)})", ""]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(L), encoding="utf-8")
    _plot(plot_path, before, after)
    print(f"wrote {out} and {plot_path}", file=sys.stderr)


INDEPENDENCE = """## Which independence the belief assumes

The belief adds log-odds, so it takes its pieces of evidence to be independent given the world. The pieces are
*views*, not answers (`bklva.belief.evidence`, fusion per view): answers read off different images - another
camera, another pose, or the same camera after the scene changed - are independent given the world; answers read
off the same image (the same camera, the same pose to the millimetre, the same pixels: `CameraFrame.view`, carried
by each `Answer.view`) are not, and are combined under a stated error model: a fraction *s* of the wrong answers
(the assumed stickiness) repeat on that image for good, the others flip independently at the rate that keeps each
single answer wrong with probability *q*. Why views: what a perceiver's error depends on is the image it reads; a
vision-language model at temperature 0 gives one answer per image, and a request the model cache has seen is the
same request.

- *s = 0*: the independent sum, as before. It is the oracle's default with the independent flip alone, whose noise
  is drawn afresh for every answer (the agent is told so, as it is told the oracle's rate). Every table above ran so.
- *s = 1*: a second answer from the same image adds nothing. It is the default for model perceivers.
- Between: at *q* = 0.1 and *s* = 0.1 (`--noise ...,sticky=0.1`) a second agreeing answer from the same image
  takes P from 0.90 to 0.978, a second view to 0.988.

A look that can only reproduce an image already used (a RISE dataset, or a robot that has not moved) is worth no
new evidence at *s* = 1: the atom is *spent* at that view, the planner does not plan that look again while the
views stay the same, the agent looks around from elsewhere first, and where nothing helps the episode ends
"stuck: no plan ...; looking again at ATOM from here would only repeat images already used". Not assumed away:
*per-object bias* (an object misjudged from every view, `--noise bias=P`) is correlated across views, and the
belief has no defence against it beyond its assumed rate. Without images (`--no-render`) no answer has a view and
every answer is an independent look. The combined grid of all the noise at once is
[noise-grid.md](noise-grid.md)."""


def _sr(c) -> str:
    return "-" if c is None else f"{100 * c['success']:.0f}% / {c['spl']:.2f}"


def _targets(after: dict) -> list[str]:
    out = []
    checks = [("success >= 90% at 0.1 on every task", [after[(t, 0.1, None)]["success"] >= 0.9 for t in TASKS]),
              ("success >= 75% at 0.2 on every task", [after[(t, 0.2, None)]["success"] >= 0.75 for t in TASKS]),
              ("mean SPL >= 0.8 at 0.1 (over the four tasks)",
               [statistics.mean(after[(t, 0.1, None)]["spl"] for t in TASKS) >= 0.8]),
              ("at 0: 100% success", [after[(t, 0.0, None)]["success"] == 1.0 for t in TASKS])]
    for name, ok in checks:
        out.append(f"- {name}: {'met' if all(ok) else 'missed'}")
    spl01 = {t: after[(t, 0.1, None)]["spl"] for t in TASKS}
    out.append("- SPL at 0.1 per task: " + ", ".join(f"{t} {v:.2f}" for t, v in spl01.items()))
    return out


def _plot(path: Path, before: dict, after: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, t in enumerate(TASKS):
        color = f"C{i}"  # one colour per task: dashed before, solid after
        for side, cells, style in (("before", before, "--"), ("after", after, "-")):
            xs = [w for w in RATES if (t, w, None) in cells]
            for ax, key in zip(axes, ("success", "spl")):
                ax.plot(xs, [cells[(t, w, None)][key] for w in xs], style, color=color, marker="o",
                        label=f"{t} ({side})")
    for ax, name in zip(axes, ("success rate", "mean SPL")):
        ax.set_xlabel("oracle wrong-answer rate")
        ax.set_ylabel(name)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
