"""Objects found by pointing: association and task success as the pointer errs (writes docs/detection.md).

Every episode runs with rendering on and the model detector (``PointingDetector``)
pointing through the *scripted pointing server* (``bklva.envs.pointing_server``), a
real OpenAI-compatible HTTP server on 127.0.0.1 that answers from the rendered
segmentation with a configurable pixel jitter, miss rate and false points - a stand-in
for Molmo, since no pointing model's weights are on this machine. Yes/No predicate
answers come from the oracle perceiver (no answer noise): what is measured is detection,
association and name resolution alone.

    python benchmarks/detection.py [--seeds 10] [--sweep-seeds N] [--big-seeds 3] [--cells all|targets|J,M,F ...]
                                   [--workers N] [--out docs/detection.md]
    python benchmarks/detection.py --check docs/data/detection.json [--cells targets] [--tasks T ...] [--seeds N]

``--check FILE`` writes no page: it runs again the episodes FILE (a ``--results`` file) records
for the chosen cells and tasks, prints every recorded field that now differs, and exits 1 where
any episode differs, 0 where none does (2 on a file it cannot read).

Association precision and recall are over object identities in an episode
(``bklva.envs.names.identity_scores``): a name is right when it always referred to one and
the same body that no earlier name held; recall counts the bodies in view that a right
name held.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import nullcontext
from pathlib import Path

from _page import command_line

from bklva.app.episode import run_task
from bklva.app.registry import ModelOptions, Perception, build_perception
from bklva.errors import BklvaError
from bklva.outputs import read_json, write_atomic
from bklva.perception.oracle import NoiseModel

HOW = """## How objects are found, named and resolved

1. **Pointing** (`PointingDetector`): per camera image and per object type of the domain, one
   request `Point to every <label> in the image.` to an OpenAI-compatible endpoint serving a
   Molmo-format pointer (`--pointer-url`, `--pointer-model`), or Molmo in-process
   (`--pointer-path`, extra `molmo`). Points are read strictly (`parse_points`): an
   unreadable or out-of-image point, a point on empty depth, a failing or timed-out request
   gives no detection and a reason in the step record. A call whose first two requests both
   fail ends there (the endpoint is down) and is a model error, as is a call in which every
   request failed: the episode ends stuck, with it as the reason.
2. **Masks and positions**: SAM (extra `sam`) or the depth window around the point: the blob
   of pixels joined to the point at about its depth (1.2 cm tolerance for small types, 3 cm
   for large ones) inside a window 12 cm wide each side at the point's depth. A small type's
   blob must not reach the window's edge and must span at most the type's size; a point off
   such a blob, or on what a small object stands on, moves to the blob nearest the camera
   within 12 px (objects stand in front of their support), else is rejected. Small objects
   whose mask is cut by the image edge or shows fewer than 30 px are not placed (another view
   shows them whole). Floor pixels (z below 1.5 cm: the robot knows its floor plane) count
   for no object; a mask lying on the floor is rejected. Position: the median of the mask's
   back-projected points, moved half the object's size further along the ray for small types
   (depth shows the near side); extent: half its 10-90 % span. Points of one type close
   together (two cameras) are merged.
3. **Association** (`bklva.belief.association`): gated by type, description and distance
   (wider for large bodies and for an object placed by the robot, not yet seen there), one to
   one by least total distance counted in units of each object's gate; what the gripper holds
   is matched near the hand, what lies in a closed drawer is not expected; misses where a
   camera should see an object are counted once per view, a once-seen object missed twice is
   dropped as a false detection; new objects get the goal's name (`box1`) or the agent's own
   (`cup1`, `cup2`, ...).
4. **Name resolution** (`bklva.envs.names`): the agent declares each name with its type and
   position (the environment's `resolve`); the environment binds it to the body whose box holds that
   position (an object the robot placed: the body on that support it acted on) and judges
   the next action against those bodies. A name bound to nothing is a phantom: acting on it
   is an illegal step, with the reason.
5. **What the agent does about what it has not seen** (`bklva.agent.robot`,
   `bklva.belief.robot`): a goal over a kind of object of which none was seen (a drawer every
   camera missed in the first view) does not end the episode; the body camera turns to each
   known object in turn first. A drawer believed non-empty in which nothing was seen is looked
   into again, at most three times.

Command line (one episode through the scripted server, oracle answers):

```
bklva run drawer-cleaning --scripted-pointing jitter=10,miss=0.1 --out run/ && bklva report run/
bklva run drawer-cleaning --noise jitter=10,miss=0.1,false=1,wrong=0.1,sticky=0.1   # all the noise at once: docs/noise-grid.md
bklva run cup-pick-place --perceiver vlm --model M --base-url URL             # the VLM points too
bklva run cup-pick-place --perceiver vlm --model M --base-url URL --pointer-url MOLMO_URL --pointer-model molmo
bklva run cup-pick-place --perceiver vlm --model M --base-url URL --detector oracle   # the simulator's masks
```

The report draws each step's masks (tinted), points (labelled with the agent's name) and
rejected points (red crosses) on the images.

Whether the episodes still behave as recorded: `python benchmarks/detection.py --check
docs/data/detection.json --cells targets` runs the recorded episodes of the chosen cells again
(`--cells 0,0,0` one cell, `--tasks`, `--seeds N` the first N seeds) and prints every recorded
field (success, SPL, association precision and recall, reason, steps; no timings) that now
differs; it exits 1 where any episode differs, 0 where none does.

Known limits: a pointer stated to make no false points (`false=0`, the target cells above)
makes every detection an object at once. One stated to make them (`false=N`, `--noise`)
founds a *tentative* object for a detection that matches nothing known: no plan acts on it
until its existence is known at the confidence, later views raise or lower it, and it is
dropped as a phantom at the floor (`docs/noise-grid.md`). The sweep's `false=1` rows above
were measured at this page's revision, before objects were evidence, when a false point made
an object the planner acted on at once. Measured since (`python benchmarks/noise_grid.py
--seeds 10 --workers 1`, 80 episodes with jitter 10 px, 10% misses, 1 false point per image
and 10% wrong answers, with and without sticky answers): 2 episodes acted on a name that
named nothing and 10 ended with a phantom believed to exist at revision 6d04398; 1 and 2 at
940ec94 (`docs/noise-grid.md`). Two false points
of one label that land close together from two views still confirm a phantom (a table leg
taken for a cup), and a real large body whose first points lie far apart on its face may
stay tentative. A point off a large body (a drawer's front) lands on whatever is behind it,
which may give a second name to the cabinet or drawer it belongs to: that costs association
precision and a few looks, not success. An object every camera missed in the first view is
unknown to the agent until a later view shows it; with a pointer stated to err, the agent
looks once at the position of each known place before it ends a goal over every object of
a kind.
"""

TASKS = ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight")
# (jitter px, miss rate, false points per image); the targets first.
TARGETS = [(0, 0.0, 0), (10, 0.1, 0)]
SWEEP = [(5, 0.0, 0), (10, 0.0, 0), (20, 0.0, 0), (0, 0.1, 0), (0, 0.2, 0), (0, 0.0, 1)]


def episode(task, seed, cell, sizes=None):
    jitter, miss, false = cell
    # The oracle's answers, objects from the model detector pointing through the scripted server
    # (as 'bklva run --scripted-pointing jitter=..,miss=..,false=..,seed=..').
    perception = Perception(scripted_pointing=f"jitter={jitter},miss={miss},false={false},seed={seed}")
    p, srv = build_perception(perception, ModelOptions(), NoiseModel(seed=seed))
    with srv:
        r = run_task(task, seed=seed, sizes=sizes, perceiver=p, pointing_server=srv)
    ids = r.identities or {"precision": float("nan"), "recall": float("nan")}
    # SPL: 0 for a failure, None (n/a, never 0) for a success whose optimum is unknown
    spl = r.spl if r.success else 0.0
    return {"seed": seed, "success": r.success, "spl": spl, "precision": ids["precision"], "recall": ids["recall"],
            "reason": r.reason, "steps": r.executed}


def _spl(x: float) -> str:
    return "n/a" if x != x else f"{x:.2f}"


def row(results):
    """success rate, mean SPL (over the episodes whose optimum is known; NaN where none is), precision, recall"""
    n = len(results)
    ok = sum(r["success"] for r in results)
    spls = [r["spl"] for r in results if r["spl"] is not None]
    return (ok / n, sum(spls) / len(spls) if spls else float("nan"), sum(r["precision"] for r in results) / n,
            sum(r["recall"] for r in results) / n)


# Fields of a result row that measure time, not behaviour: never compared by --check (the rows
# written so far hold none; a field of this name added later stays out of the comparison).
TIMINGS = ("seconds", "wall_s")


def cells_of(specs) -> list:
    """The cells named by --cells: 'all', 'targets', or JITTER,MISS,FALSE each (as in TARGETS)."""
    out = []
    for spec in specs:
        if spec in ("all", "targets"):
            add = TARGETS + ([] if spec == "targets" else SWEEP)
        else:
            parts = spec.split(",")
            try:
                j, m, f = (float(x) for x in parts) if len(parts) == 3 else (None,) * 3
                add = [] if j is None else [(int(j) if j.is_integer() else j, m, int(f) if f.is_integer() else f)]
            except ValueError:
                add = []
            if not add:
                raise BklvaError(f"--cells: {spec!r} is not 'all', 'targets' or JITTER,MISS,FALSE (such as 10,0.1,0)")
        out += [c for c in add if c not in out]
    return out


def _same(a, b) -> bool:
    # JSON's spelling compares NaN (precision where no identity was scored) equal to itself.
    return json.dumps(a) == json.dumps(b)


def differences(now: dict, recorded: dict) -> list[str]:
    """Each recorded field (its seed and timings aside) whose value the episode run again does not have."""
    return [f"{k} {recorded[k]!r} recorded, {now.get(k, '(none)')!r} now" for k in recorded
            if k != "seed" and k not in TIMINGS and not _same(now.get(k), recorded[k])]


def match(now: dict, rows: list) -> dict:
    """seed -> the differences of the episode run again from its recorded row ([] where the same).

    Rows that hold their seed are compared by it. Older rows hold none and lie in the order the
    episodes finished, not by seed, so each episode is matched to an equal recorded row, the one at
    its own position first (equal rows are interchangeable, so taking any equal one loses nothing);
    one with no equal row left is told apart from the nearest row left."""
    if all("seed" in r for r in rows):
        by_seed = {r["seed"]: r for r in rows}
        return {s: differences(g, by_seed[s]) for s, g in now.items()}
    free = list(range(len(rows)))
    out, left = {}, []
    for s, g in sorted(now.items()):
        j = next((j for j in ([s] if s in free else []) + free if not differences(g, rows[j])), None)
        if j is None:
            left.append(s)
        else:
            free.remove(j)
            out[s] = []
    for s in left:
        near = min(free or range(len(rows)), key=lambda j: (len(differences(now[s], rows[j])), j != s))
        out[s] = [f"no recorded episode of this cell and task is the same (they hold no seeds); against the "
                  f"nearest: " + "; ".join(differences(now[s], rows[near]))]
        if near in free:
            free.remove(near)
    return out


def recorded_rows(doc, path) -> dict:
    """(cell, task) -> the recorded rows of a --results file, its layout checked."""
    try:
        rows = {(tuple(float(x) for x in c), t): list(r) for c, t, r in doc["rows"]}
        if all(len(c) == 3 and isinstance(t, str) and all(isinstance(x, dict) for x in r)
               for (c, t), r in rows.items()):
            return rows
    except (KeyError, TypeError, ValueError):
        pass
    raise BklvaError("not a results file of benchmarks/detection.py (its 'rows' are not [[J, M, F], task, [row, ...]])",
                     path=str(path))


def check(path, cells, tasks=TASKS, seeds=None, workers=1, run=None, say=print) -> int:
    """Run the episodes recorded in ``path`` for ``cells`` x ``tasks`` (their first ``seeds``) again;
    every difference said; the number of episodes that differ."""
    doc = read_json(path, "the recorded results")
    rows = recorded_rows(doc, path)
    jobs = []
    for cell in cells:
        for task in tasks:
            if (cell, task) not in rows:
                raise BklvaError(f"no recorded episodes of cell {cell} and task {task}", path=str(path))
            recorded = rows[(cell, task)]
            # the plan runs seeds from 0, one per row
            all_seeds = [r["seed"] for r in recorded] if all("seed" in r for r in recorded) else range(len(recorded))
            jobs += [(cell, task, s) for s in all_seeds if seeds is None or s < seeds]
    say(f"checking {len(jobs)} episodes recorded in {path} (code {doc.get('revision', 'unknown')}) "
        f"on code {_revision()}", flush=True)
    differ = 0
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as pool:
        # Side by side in processes where asked; each (cell, task) said as soon as its episodes are in.
        run = run or episode
        pending = {j: pool.submit(run, j[1], j[2], j[0]) for j in jobs} if pool else {}
        for cell, task in dict.fromkeys((c, t) for c, t, _ in jobs):
            mine = [j for j in jobs if j[:2] == (cell, task)]
            now = {s: pending[j].result() if pool else run(task, s, cell) for j in mine for s in [j[2]]}
            bad = {s: d for s, d in match(now, rows[(cell, task)]).items() if d}
            differ += len(bad)
            say(f"{cell} {task}: {len(now)} episodes, " + (f"{len(bad)} differ" if bad else "all as recorded"),
                flush=True)
            for s, d in sorted(bad.items()):
                say(f"  seed {s}: " + "; ".join(d), flush=True)
    say(f"{differ} of {len(jobs)} episodes differ from the record", flush=True)
    return differ

REVISION = ["unknown"]  # the code revision the episodes ran on (set by main, or read from --page-from's file)


def _revision() -> str:
    root = Path(__file__).resolve().parent.parent
    rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip() or "unknown"
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "src"], capture_output=True,
                           text=True).stdout.strip()
    return rev + ("+uncommitted" if dirty else "")


def page(rows, big, seeds, machine, seconds, partial):
    lines = ["# Objects found by pointing: detection, association, name resolution", "",
             f"Written by `{COMMAND}` from real runs" + (" (partial: the run was cut short)" if partial else "")
             + f"; seeds from 0 ({seeds} for the target cells, the count is in each row), rendering on (320x240), "
             f"on {machine}" + ("" if seconds is None else f", {seconds:.0f} s in all")
             + f"; code {REVISION[0]}; data `docs/data/detection.json` (`--page-from` writes the page again from it).", "",
             "Objects come from the model detector (`bklva.perception.pointing.PointingDetector`) pointing through the "
             "**scripted pointing server** (`bklva.envs.pointing_server`): a real OpenAI-compatible HTTP server on "
             "127.0.0.1 that answers Molmo-format points from the rendered segmentation, moved by a pixel jitter "
             "(uniform in a disc of that radius), dropped at the miss rate, plus false points per image at random "
             "pixels under random labels. It is a stand-in for Molmo, not a model. Yes/No predicate answers come from "
             "the oracle perceiver without noise, read through the agent's own names (the environment resolves each "
             "name by the position the agent holds for it). The agent names every object itself.", "",
             "Association precision: names that always referred to one and the same body no earlier name held, over "
             "all names made; recall: bodies in view held by such a name, over all bodies in view "
             "(`bklva.envs.names.identity_scores`).", "",
             "| jitter (px) | miss | false points / image | task | seeds | success | SPL | assoc. precision | assoc. recall |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (cell, task), res in rows.items():
        s, spl, pr, rc = row(res)
        lines.append(f"| {cell[0]} | {cell[1]:.0%} | {cell[2]} | {task} | {len(res)} | {s:.0%} | {_spl(spl)} | {pr:.2f} | {rc:.2f} |")
    if big:
        s, spl, pr, rc = row(big)
        lines += ["", f"Drawer cleaning with 8 drawers (`--size drawers=8`), no pointing noise, {len(big)} seeds: "
                  f"success {s:.0%}, SPL {_spl(spl)}, association precision {pr:.2f}, recall {rc:.2f}."]
    lines += ["", "## Against the targets", ""]
    lines_after = HOW.splitlines()
    notes = []
    for (cell, task), res in rows.items():
        s, _, pr, rc = row(res)
        if cell == (0, 0.0, 0) and (s < 1 or pr < 1 or rc < 1):
            notes.append(f"- no noise, {task}: success {s:.0%}, precision {pr:.2f}, recall {rc:.2f} (target 100%)")
        if cell == (10, 0.1, 0) and s < 0.9:
            notes.append(f"- 10 px jitter, 10% misses, {task}: success {s:.0%} (target >= 90%)")
    if big and row(big)[0] < 1:
        notes.append(f"- 8 drawers at no noise: success {row(big)[0]:.0%} (target: solved)")
    met = []
    for cell, what, ok in (((0, 0.0, 0), "no noise: 100% success and association precision and recall 1.00",
                            lambda s, pr, rc: s == 1 and pr == 1 and rc == 1),
                           ((10, 0.1, 0), "10 px jitter with 10% misses: at least 90% success",
                            lambda s, pr, rc: s >= 0.9)):
        cells = [(task, row(res)) for (c, task), res in rows.items() if c == cell]
        if cells and all(ok(r[0], r[2], r[3]) for _, r in cells):
            met.append(f"- {what} on {' / '.join(t for t, _ in cells)}: met "
                       f"(success {' / '.join(f'{r[0]:.0%}' for _, r in cells)})")
    if big and row(big)[0] == 1:
        met.append(f"- drawer cleaning at 8 drawers solved at no noise: met ({len(big)} of {len(big)} seeds)")
    lines += notes + met or ["No target cell has run yet."]
    fails = sorted({r["reason"] for res in rows.values() for r in res if not r["success"]})
    if fails:
        lines += ["", "Failure reasons seen:", ""] + [f"- {f}" for f in fails[:20]]
    return "\n".join(lines + [""] + lines_after) + "\n"


COMMAND = "python benchmarks/detection.py"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=None,
                    help="seeds from 0 of the target cells (default 10; with --check: the first N recorded, default all)")
    ap.add_argument("--cells", nargs="+", default=["all"], metavar="all|targets|J,M,F",
                    help="the cells: all (default), the targets, or each as jitter,miss,false")
    ap.add_argument("--check", default=None, metavar="FILE",
                    help="no page: run the episodes a --results file records again and print every difference "
                         "(exit 1 where any differ)")
    ap.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS), help="with --check: the tasks")
    ap.add_argument("--big-seeds", type=int, default=3, help="seeds of the 8-drawer run (default 3)")
    ap.add_argument("--sweep-seeds", type=int, default=None, help="seeds of the cells beyond the targets (default --seeds)")
    ap.add_argument("--out", default="docs/detection.md")
    ap.add_argument("--workers", type=int, default=1, help="episodes run side by side in processes (default 1)")
    ap.add_argument("--results", default=None, metavar="FILE", help="also write every episode's result as JSON")
    ap.add_argument("--page-from", default=None, metavar="FILE",
                    help="write the page again from a --results file of an earlier run (no episodes run)")
    return ap


def main(argv=None):
    global COMMAND
    a = _parser().parse_args(argv)
    try:
        cells = cells_of(a.cells)
        if a.check:
            return 1 if check(a.check, cells, a.tasks, a.seeds, a.workers) else 0
    except BklvaError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    a.seeds = 10 if a.seeds is None else a.seeds
    if not a.page_from:
        # How many processes ran and where the rows were kept change nothing in them.
        args, skip = [], False
        for x in (sys.argv if argv is None else [sys.argv[0], *argv]):
            if skip or x in ("--workers", "--results"):
                skip = not skip
                continue
            if x.split("=", 1)[0] not in ("--workers", "--results"):
                args.append(x)
        COMMAND = command_line(args)
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    if a.page_from:
        doc = json.loads(Path(a.page_from).read_text())
        COMMAND = doc.get("command", COMMAND)
        REVISION[0] = doc.get("revision", "unknown")
        rows = {(tuple(c), t): r for c, t, r in doc["rows"]}
        write_atomic(Path(a.out), page(rows, doc["big"], doc.get("seeds", a.seeds), doc.get("machine", machine),
                                       doc.get("seconds"), doc.get("partial", True)))
        return 0
    REVISION[0] = _revision()
    rows, big = {}, []
    start = time.perf_counter()
    plan = [("cell", c, t) for c in cells[:2] for t in TASKS] + [("big", None, None)] + \
           [("cell", c, t) for c in cells[2:] for t in TASKS]
    # Every episode on its own (each starts its own scripted server on a free port), so that
    # --workers processes run them side by side; rows fill in the plan's order.
    jobs = []
    for kind, cell, task in plan:
        if kind == "big":
            jobs += [(("big", None, None), ("drawer-cleaning", s, (0, 0.0, 0), {"drawers": 8})) for s in range(a.big_seeds)]
        else:
            n = a.seeds if cell in TARGETS or a.sweep_seeds is None else a.sweep_seeds
            jobs += [(("cell", cell, task), (task, s, cell, None)) for s in range(n)]
    expected = {}
    for key, _ in jobs:
        expected[key] = expected.get(key, 0) + 1
    got: dict = {}
    done = 0
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        futures = {pool.submit(episode, *args): key for key, args in jobs}
        for fut in as_completed(futures):
            key = futures[fut]
            got.setdefault(key, []).append(fut.result())
            done += 1
            if len(got[key]) == expected[key]:
                if key[0] == "big":
                    big = got[key]
                else:
                    rows[(key[1], key[2])] = got[key]
                    s, spl, pr, rc = row(got[key])
                    print(f"{key[1]} {key[2]}: success {s:.0%} SPL {_spl(spl)} precision {pr:.2f} recall {rc:.2f}", flush=True)
                # rows in the plan's order, whatever order they finished in
                rows = {k: rows[k] for k in [(c, t) for kind, c, t in plan if kind == "cell"] if k in rows}
                partial = done < len(jobs)
                write_atomic(Path(a.out), page(rows, big, a.seeds, machine, time.perf_counter() - start, partial))
                if a.results:
                    write_atomic(Path(a.results), json.dumps({"rows": [[list(c), t, r] for (c, t), r in rows.items()],
                                                              "big": big, "seeds": a.seeds, "machine": machine,
                                                              "seconds": time.perf_counter() - start,
                                                              "command": COMMAND, "revision": REVISION[0],
                                                              "partial": partial}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
