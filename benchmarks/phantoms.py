"""Phantom objects under noisy pointing: success, and phantoms left in the final belief.

Runs ``bklva run TASK --seed S --scripted-pointing SPEC --noise-wrong P`` as the command line
does (the scripted pointing server, the oracle's answers flipped with probability P), one
episode at a time, and counts per episode the objects the final belief holds as existing
that the environment binds to no body (a *phantom*), besides success, luck and the reason.
Works against any revision of bklva on ``PYTHONPATH`` (a revision without tentative objects
holds every object as existing).

    python benchmarks/phantoms.py [--tasks T1,T2] [--seeds 101-110] [--pointing SPEC]
                                  [--noise-wrong P] [--json FILE] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import bklva.app.episode as episode_module
from bklva.app.episode import run_task
from bklva.app.registry import ModelOptions, Perception, build_perception
from bklva.envs.robot import RobotEnv
from bklva.perception.oracle import NoiseModel

TASKS = ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight")


class _Recorded(RobotEnv):
    """The episode's environment, kept for reading its name binding after the run (evaluation only)."""

    last: RobotEnv | None = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _Recorded.last = self


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def one(task: str, seed: int, pointing: str, wrong: float) -> dict:
    noise = NoiseModel(wrong, 0.0, seed)
    perceiver, server = build_perception(Perception(scripted_pointing=pointing), ModelOptions(), noise)
    t0 = time.perf_counter()
    try:
        r = run_task(task, seed=seed, noise=noise, perceiver=perceiver, pointing_server=server)
    finally:
        if server is not None:
            server.close()
    env = _Recorded.last
    belief = r.episode.belief
    objects = belief.objects if belief is not None else ()
    unsure = getattr(belief, "tentative", frozenset())  # objects not known to exist (none before them)
    tentative = sorted(o.name for o in objects if o.name in unsure)
    phantoms = sorted(o.name for o in objects if o.name not in unsure and env is not None
                      and env.resolve_name(o.name) is None)
    return {"task": task, "seed": seed, "success": r.success, "lucky": r.lucky, "reason": r.reason,
            "phantoms": phantoms, "tentative": tentative, "wrong_beliefs": list(r.wrong_beliefs),
            "executed": r.executed, "optimal": r.optimal, "wall_seconds": round(time.perf_counter() - t0, 1)}


def _shown_argv(argv: list[str]) -> list[str]:
    """The options as recorded: without ``--json FILE``, the data file's own name (a path of
    this machine, which would say nothing elsewhere)."""
    shown, it = [], iter(argv)
    for a in it:
        if a == "--json":
            next(it, None)
        elif not a.startswith("--json="):
            shown.append(a)
    return shown


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--seeds", default="101-110")
    ap.add_argument("--pointing", default="jitter=10,miss=0.1,false=1")
    ap.add_argument("--noise-wrong", type=float, default=0.1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--workers", type=int, default=1, help="episodes at once (processes)")
    args = ap.parse_args(argv)
    episode_module.RobotEnv = _Recorded  # to read the episode's name binding after the run (workers fork)
    jobs = [(task, seed, args.pointing, args.noise_wrong) for task in args.tasks.split(",") for seed in seeds_of(args.seeds)]
    rows = []
    with ProcessPoolExecutor(args.workers) as pool:
        for row in pool.map(one, *zip(*jobs)):
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| task | episodes | success | success with a phantom held | lucky | phantoms held at the end |")
    print("|---|---:|---:|---:|---:|---:|")
    for task in args.tasks.split(","):
        rs = [r for r in rows if r["task"] == task]
        print(f"| {task} | {len(rs)} | {sum(r['success'] for r in rs)} | "
              f"{sum(1 for r in rs if r['success'] and r['phantoms'])} | {sum(r['lucky'] for r in rs)} | "
              f"{sum(len(r['phantoms']) for r in rs)} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"argv": _shown_argv(sys.argv[1:]), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
