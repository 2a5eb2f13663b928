"""Episodes per minute of one sweep on the local pool and on Ray: written into docs/distributed.md.

    python benchmarks/throughput.py                       # 4 tasks x 2 methods x 5 seeds, no rendering
    python benchmarks/throughput.py --seeds 2 --out /tmp/distributed.md   # a quick look

The same sweep (``bklva eval --methods bklva,random --no-render``) runs, each time into a
fresh folder, on: the local pool with 1 and 2 worker processes, and a local Ray started with
1 and 2 CPUs (``--backend ray --workers 1|2``). Ray's start-up is timed on its own; the
sweep's time is from the first episode submitted to the last recorded. Every run must give
the same successes, SPL and actions per episode as the first, or the script stops.

Ray's overhead per episode is (Ray sweep time - local sweep time) / episodes at the same
number of workers: what dispatching a task, shipping the episode's record back and unpacking
it cost beyond the episode itself. The page also says how busy the machine was while it ran
(/proc/stat, the load average).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _page import REPO, add_force, check_partial, command_line, shown_path  # noqa: E402

from bklva.app.backends import LocalBackend, RayBackend  # noqa: E402
from bklva.app.runner import EvalConfig, run_eval  # noqa: E402

TASKS = ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight")
DEFAULT_OUT = REPO / "docs" / "distributed.md"
DEFAULT_DATA = REPO / "docs" / "data" / "throughput.json"


def cpu_busy() -> float | None:
    """Busy CPU seconds of the whole machine so far (every process), from /proc/stat."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    ticks = [int(x) for x in fields]
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)
    return (sum(ticks[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def outcome(rows: list[dict]) -> dict:
    return {r["key"]: (r["success"], r["spl"], r["executed"]) for r in rows}


def run(name: str, backend, cfg: EvalConfig) -> dict:
    busy0, t0 = cpu_busy(), time.perf_counter()
    startup = 0.0
    if isinstance(backend, RayBackend):
        backend.__enter__()  # started here, so that run_eval's own entry finds it running
        startup = backend.startup_seconds
    try:
        t1 = time.perf_counter()
        rows = run_eval(cfg, progress=False, backend=backend)
        sweep = time.perf_counter() - t1
    finally:
        if isinstance(backend, RayBackend):
            backend.__exit__(None, None, None)
    total = time.perf_counter() - t0
    busy1 = cpu_busy()
    r = {"name": name, "episodes": len(rows), "startup": startup, "sweep": sweep, "total": total, "rows": rows,
         "episode_seconds": sum(float(x.get("seconds") or 0) for x in rows)}
    if busy0 is not None and busy1 is not None:
        r["machine_busy"] = busy1 - busy0
    print(f"throughput.py: {name}: {len(rows)} episodes, sweep {sweep:.1f} s, start-up {startup:.1f} s",
          file=sys.stderr, flush=True)
    return r


def git_revision() -> str:
    out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return out.stdout.strip() or "unknown"


def page(results: list[dict], meta: dict) -> str:
    by = {r["name"]: r for r in results}
    n = results[0]["episodes"]
    lines = [
        "# Distributed evaluation: `bklva eval --backend ray`",
        "",
        "`bklva eval` runs its episodes on a local process pool (`--backend local`, the default) or as",
        "[Ray](https://docs.ray.io) tasks (`--backend ray`, the `ray` extra: `pip install 'bklva[ray]'`),",
        "on this machine or on a cluster. The same episode function runs on both, and the report is the same",
        "whichever ran it.",
        "",
        "## How a sweep runs on Ray",
        "",
        "- **One writer.** The driver (the `bklva eval` process) alone appends to `OUT/results.jsonl`, one",
        "  line per episode, flushed and synced the moment the episode's result arrives. Workers only compute.",
        "  A rerun skips every episode the file holds, whichever backend wrote it: a sweep begun on the local",
        "  pool can finish on Ray and the other way round.",
        "- **Records come back.** A worker records its episode (steps, belief, images) in a temporary folder",
        "  and sends it back packed with the result; the driver puts it at `OUT/episodes/<key>/` in one step.",
        "  With `--ray-shared-out` (`--out` on a filesystem every node mounts at the same path) workers write",
        "  there themselves instead.",
        "- **Failures are bounded.** An episode whose worker raised, was lost (a crashed process, a dead node)",
        "  or ran past `--episode-timeout` (default 3600 s; its worker is stopped) runs again, up to",
        "  `--attempts` runs (default 3); then it is recorded as an error row whose reason says why",
        "  (`error: the worker was lost (WorkerCrashedError: ...) (attempt 3 of 3)`). The driver polls twice a",
        "  second, so a sweep never waits without a bound. Each retry is one warning line on stderr. The local",
        "  pool does the same with more than one worker (it cannot tell which episode killed a worker, so every",
        "  episode running then is charged a run; `--workers 1` runs episodes in the driver, unguarded).",
        "- **Model calls.** `--model-rate N` holds the requests of all workers together to N a minute: one",
        "  Ray actor books the request slots (locally, one counter in shared memory). Every worker reads and",
        "  writes the same model cache (`--cache-dir`, written atomically: a file is complete or absent), and",
        "  each episode's accounting (calls, cache hits, tokens, latency, retries, failures) travels in its row,",
        "  so `summary.json` and `summary.md` sum them across workers exactly as for the local pool. A run",
        "  whose worker was lost takes its accounting with it: calls it made before it died are not counted.",
        "- **Progress** is the driver's: the same bar (`episodes done / total`), with a count of retried runs.",
        "",
        "## On a cluster",
        "",
        "Install the same bklva (with the `ray` extra and the extras your methods need) on every node, then:",
        "",
        "```sh",
        "# on the head node",
        "ray start --head --port=6379",
        "# on every other node",
        "ray start --address=HEAD_IP:6379",
        "# from the head node (or any machine that reaches it)",
        "bklva eval --backend ray --ray-address HEAD_IP:6379 --methods bklva,bklva-vlm --model gpt-4o \\",
        "    --seeds 10 --noise-wrong 0,0.1,0.2 --cache-dir /shared/bklva-cache --model-rate 300 --out eval",
        "```",
        "",
        "- Without `--ray-address` (and without `$RAY_ADDRESS`, which Ray reads as the address) the command",
        "  starts a Ray on this machine with `--workers` CPUs (default 2) and stops it at the end;",
        "  `--ray-address auto` joins the cluster this machine is part of.",
        "- With an address, `--workers W` caps the episodes in flight (default: every CPU of the cluster).",
        "- Workers call the model server themselves: start Ray on each node with `OPENAI_API_KEY` (and",
        "  `OPENAI_BASE_URL`, if you use one) in its environment. bklva does not send the key through Ray.",
        "  The server URL and the cache folder are decided on the driver and given to every worker.",
        "- Put `--cache-dir` on a filesystem every node shares, so that one worker's answer is every worker's.",
        "- If the driver is killed, rerun the same command: finished episodes are kept, the rest run.",
        "- A Ray worker imports bklva when it starts: keep the installed code unchanged while a sweep runs",
        "  (an editable install changed mid-sweep gives later episodes the new code).",
        "",
        "From Python:",
        "",
        "```python",
        "from bklva.app.backends import RayBackend",
        "from bklva.app.runner import EvalConfig, run_eval",
        "",
        "cfg = EvalConfig(tasks=(\"drawer-cleaning\",), methods=(\"bklva\",), seeds=10, out=\"eval\", render=False)",
        "rows = run_eval(cfg, backend=RayBackend(\"HEAD_IP:6379\", attempts=3, timeout=3600))",
        "```",
        "",
        "`benchmarks/clg.py --backend ray [--ray-address ADDR]` runs the CLG instances the same way.",
        "",
        "## Throughput on this machine",
        "",
        f"The sweep: {', '.join(meta['tasks'])}; methods bklva and random; {meta['seeds']} seeds; no rendering:",
        f"{n} episodes, every run into a fresh folder. Command (from the repository root):",
        "",
        "```sh",
        meta["command"],
        "```",
        "",
        f"Machine: {meta['machine']}; {meta['date']}; bklva {meta['revision']}"
        + (f"; data `{meta['data']}`." if meta.get("data") else "."),
        f"**These numbers are from {meta['cpus']} shared, loaded cores** (other engineers' builds and tests ran "
        f"beside it): the machine's CPUs were {meta['busy_share']:.0%} busy over the run, all processes counted "
        f"(from /proc/stat), and the 1-minute load average was {meta['load'][0]:.1f} at the start and "
        f"{meta['load'][1]:.1f} at the end. Take the ratios rather than the absolute rates.",
        "",
        f"Each configuration ran {meta['repeat']} time(s); the table shows the fastest sweep (every run's time",
        "in brackets).",
        "",
        "| backend | workers | Ray start-up (s) | sweep (s) | episodes / minute | sum of episodes' own time (s) "
        "| worker time outside episodes, per episode (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        backend, workers = r["name"].split("-")
        runs = ", ".join(f"{x:.1f}" for x in r["sweeps"])
        start = ", ".join(f"{x:.1f}" for x in r["startups"]) if backend == "ray" else "-"
        outside = ", ".join(f"{x:.0f}" for x in r["outside"])
        lines.append(f"| {backend} | {workers} | {start} | {r['sweep']:.1f} ({runs}) | "
                     f"{60 * r['episodes'] / r['sweep']:.1f} | {r['episode_seconds']:.1f} | {outside} |")
    lines += ["", "Ray's overhead per episode, two ways (fastest runs; the second is measured within each run, so the",
              "load's drift between runs moves it less):", ""]
    for w in meta["workers"]:
        lo, ra = by.get(f"local-{w}"), by.get(f"ray-{w}")
        if lo and ra:
            med = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
            lines.append(f"- {w} worker(s): (Ray sweep - local sweep) / episodes = "
                         f"{1000 * (ra['sweep'] - lo['sweep']) / n:+.0f} ms; worker time outside episodes, Ray minus "
                         f"local (medians) = {med(ra['outside']) - med(lo['outside']):+.0f} ms; and "
                         f"{min(ra['startups']):.1f} s or more to start Ray, once per sweep")
    lines += [
        "",
        "\"sweep\" runs from the first episode submitted to the last one recorded and the tables written (for Ray,",
        "after start-up); \"episodes' own time\" sums each episode's `seconds` as its worker measured it; \"worker time",
        "outside episodes\" is (sweep x workers - episodes' own time) / episodes: dispatch, shipping, recording, idle",
        f"slots at the end. On this loaded machine two runs of the same configuration differed by up to "
        f"{meta['spread']:.0%}",
        "(the brackets): a difference between the backends smaller than that is within the noise. A fresh Ray",
        "worker imports bklva at its first episode (inside the sweep's time); a local pool's forked workers inherit",
        "the driver's imports. What Ray is for is not measured here: more machines than one, and episodes that",
        "wait on model calls rather than compute. Every run gave the",
        "same successes, SPL and actions per episode (the script checks). The local backend with one worker",
        "runs the episodes in the driver process itself. A Ray worker is a long-lived",
        "process, like a pool worker; what Ray adds per episode is the task's dispatch, the packed episode",
        "record's trip back, and unpacking it on the driver. The tests (tests/test_ray_backend.py) check",
        "the rest: identical results to the local pool, resume after a killed driver, a lost worker retried.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5, metavar="N")
    ap.add_argument("--tasks", default=",".join(TASKS), metavar="T1,T2")
    ap.add_argument("--workers", default="1,2", metavar="W1,W2", help="worker counts to measure (default 1,2)")
    ap.add_argument("--repeat", type=int, default=3, metavar="N", help="runs of each configuration; the fastest counts "
                    "(default 3)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="FILE",
                    help=f"page to write (default {shown_path(DEFAULT_OUT)})")
    ap.add_argument("--json", type=Path, default=DEFAULT_DATA, metavar="FILE",
                    help=f"the page's data: every configuration's runs and the run's facts (default {shown_path(DEFAULT_DATA)})")
    add_force(ap)
    args = ap.parse_args(argv)
    check_partial(ap, args, [o for o, partial in (("--tasks", args.tasks != ",".join(TASKS)), ("--seeds", args.seeds != 5), ("--workers", args.workers != "1,2"), ("--repeat", args.repeat != 3)) if partial], (DEFAULT_OUT, DEFAULT_DATA))  # quick looks stay out of docs
    workers = [int(w) for w in args.workers.split(",") if w.strip()]
    tasks = tuple(t.strip() for t in args.tasks.split(",") if t.strip())
    busy0, load0, t0 = cpu_busy(), os.getloadavg()[0], time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="bklva-throughput-") as tmp:
        base = EvalConfig(tasks=tasks, methods=("bklva", "random"), seeds=args.seeds, render=False,
                          cache_dir=str(Path(tmp) / "cache"), out="unset")
        # Warm-up, not timed: imports, the planner binaries and the file cache, for every configuration alike.
        run_eval(replace(base, seeds=1, out=str(Path(tmp) / "warm-up")), progress=False, backend=LocalBackend(1))
        names = [f"{kind}-{w}" for w in workers for kind in ("local", "ray")]
        runs: dict[str, list[dict]] = {name: [] for name in names}
        # Round by round, every configuration once per round: the machine's load drifts over minutes,
        # and this way each configuration sees every part of it.
        for k in range(args.repeat):
            for name in names:
                kind, w = name.split("-")
                backend = LocalBackend(int(w)) if kind == "local" else RayBackend(workers=int(w))
                r = run(name, backend, replace(base, workers=int(w), out=str(Path(tmp) / f"{name}-{k}")))
                first = next((x[0] for x in runs.values() if x), None)
                if first is not None and outcome(r["rows"]) != outcome(first["rows"]):
                    a, b = outcome(first["rows"]), outcome(r["rows"])
                    diff = "; ".join(f"{k}: {a.get(k)} vs {b.get(k)}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))
                    print(f"throughput.py: error: {name} gave other results than {first['name']} "
                          f"(success, SPL, actions): {diff}", file=sys.stderr)
                    return 1
                runs[name].append(r)
        for name in names:
            best = dict(min(runs[name], key=lambda r: r["sweep"]))
            best["sweeps"] = [r["sweep"] for r in runs[name]]
            best["startups"] = [r["startup"] for r in runs[name]]
            best["outside"] = [1000 * (r["sweep"] * int(name.split("-")[1]) - r["episode_seconds"]) / r["episodes"]
                               for r in runs[name]]
            results.append(best)
    wall = time.perf_counter() - t0
    busy1 = cpu_busy()
    cpus = os.cpu_count() or 1
    busy = (busy1 - busy0) / (wall * cpus) if busy0 is not None and busy1 is not None else float("nan")
    meta = {"command": command_line(), "tasks": tasks, "seeds": args.seeds, "workers": workers, "cpus": cpus,
            "machine": f"{platform.machine()}, {cpus} cores, {platform.system()} {platform.release()}, "
                       f"Python {platform.python_version()}",
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "revision": git_revision(),
            "busy_share": busy, "repeat": args.repeat,
            "spread": max((max(r["sweeps"]) - min(r["sweeps"])) / min(r["sweeps"]) for r in results), "load": (load0, os.getloadavg()[0]),
            "data": shown_path(args.json)}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"meta": meta, "results": [{k: v for k, v in r.items() if k != "rows"} for r in results]},
                                    indent=1, default=str) + "\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_page = args.out.with_name(f".{args.out.name}.tmp")
    tmp_page.write_text(page(results, meta))
    os.replace(tmp_page, args.out)
    print(f"throughput.py: wrote {shown_path(args.out)} ({wall:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
