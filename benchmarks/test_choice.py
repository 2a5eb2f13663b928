"""Tests chosen by information: tests per run on a binary search as the number of points N grows.

A secret is one of N points in a row; a test at point p tells whether the secret lies below p;
one guess (a single try) must name the secret. The problem is written in LW1's dialect, in the
shape of LW1's binary-search encoding: the secret is a multi-valued variable, the order of the
points a table known from the start (`(before p q)` for every p < q), and a test's two sensing
models tie its outcome to the table (an invariant: no action changes it). A binary search
needs about log2(N) tests.

Two ways of choosing the tests, each over the same hidden worlds:

* *informative*: bklva's default (`AgentConfig.choose_tests`): before a planned test, the agent
  makes instead the test of the same schema that settles it in one outcome and splits the
  possible worlds most evenly (`bklva.agent.lookahead.most_informative`);
* *as hoped*: the optimistic plan's own tests (`choose_tests=False`): each plan assumes its test
  comes out as hoped and guesses at once, so each test rules out a point or two.

    python benchmarks/test_choice.py                          # N = 8 ... 1024, docs/test-choice.md
    python benchmarks/test_choice.py --sizes 8,16 --out /tmp/tc.md
    python benchmarks/test_choice.py --page-from docs/data/test-choice.json   # the page again, no runs

Each run is verified by bklva's independent replay; the page gives the mean and the largest
number of tests per run beside log2(N), the actions, planner calls and planning seconds, the
seconds the initial belief takes, and the size of the K-translation the planner gets: in the
compact form bklva writes now (``bklva.compile.inference``) and in the direct form it wrote
before (one inference action per clause and literal), and where the committed page had them,
its initial-belief seconds as before (``--translate-sizes``: sizes whose translation is measured
without running the agent).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from bklva.outputs import write_atomic

from _page import command_line, shown_path
from clg import git_revision

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "test-choice.md"
DEFAULT_JSON = REPO / "docs" / "data" / "test-choice.json"
DEFAULT_SIZES = (8, 16, 32, 50, 64, 128, 256, 512, 1024)
DEFAULT_TRANSLATE_SIZES = ()  # sizes translated only, without running the agent
DIRECT_BUILT_MAX = 128  # the direct form is built (and timed) up to this size; beyond, its literals are counted
DEFAULT_RUNS = 5
DEFAULT_BASELINE_MAX = 50  # the optimistic tests take N planner calls: run them up to this N
EXIT_OK, EXIT_UNSOLVED, EXIT_USAGE = 0, 1, 2

# The domain in LW1's dialect: a multi-valued secret, a binary observable, a test with one
# sensing model per outcome, and one guess.
DOMAIN = """(define (domain search-row)
  (:types point)
  (:predicates (secret ?p - point) (before ?p ?q - point) (below) (may-guess) (found))
  (:variable where (forall (?p - point) (secret ?p)))
  (:obs-variable answer (below))
  (:action test
    :parameters (?p - point)
    :sensing (model-for answer (below) (exists (?q - point) (and (secret ?q) (before ?q ?p))))
             (model-for answer (not (below)) (or (secret ?p) (exists (?q - point) (and (secret ?q) (before ?p ?q))))))
  (:action guess
    :parameters (?p - point)
    :precondition (may-guess)
    :effect (and (not (may-guess)) (when (secret ?p) (found)))))
"""


def write_problem(n: int, folder: Path, runs: int) -> Path:
    """The size-``n`` problem and domain in ``folder``, with ``runs`` hidden worlds spread over the points."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "d.pddl").write_text(DOMAIN)
    points = " ".join(f"p{i}" for i in range(n))
    order = "\n    ".join(" ".join(f"(before p{i} p{j})" for j in range(i + 1, n)) for i in range(n - 1))
    (folder / "p.pddl").write_text(
        f"(define (problem search-row-{n})\n  (:domain search-row)\n  (:objects {points} - point)\n"
        f"  (:init (may-guess)\n    {order})\n  (:goal (found)))\n")
    k = min(runs, n)
    secrets = sorted({(i * n) // k + (n // k) // 2 for i in range(k)})  # evenly spread over the row
    hidden = "\n".join(f"  (:hidden (secret p{i}))" for i in secrets)
    (folder / "hidden.pddl").write_text(f"(define (problem search-row-{n})\n{hidden})\n")
    return folder


def translation_size(n: int, folder: Path) -> dict:
    """The K-translation of the size-``n`` problem from its initial knowledge, in the compact form
    (the default) and the direct form: actions, precondition literals, rules and their body literals,
    and the seconds to translate (what every planner call grows with).

    The knowledge is the ground task's own (its facts known true, the atoms neither facts nor
    uncertain known false), which is what the initial belief knows here, so no worlds are built.
    """
    from bklva.compile.inference import direct_size
    from bklva.compile.ktranslate import k_translate
    from bklva.pddl.ground import ground
    from bklva.pddl.reader import load_task

    d = write_problem(n, folder / f"search-row-{n}", 1)
    g = ground(load_task(d / "d.pddl", d / "p.pddl")[0])
    uncertain = set(g.uncertain)
    known_false = [a for a in g.fluents if a not in g.facts and a not in uncertain]
    out = {}
    for form, compact in (("compact", None), ("direct", False)):
        if form == "direct" and n > DIRECT_BUILT_MAX:
            # counted, not built: the clauses' inference literals plus the other actions' preconditions
            usable = [(c, (), c.literals) for c in g.invariant_clauses]
            out[form] = {"inference_literals": direct_size(usable), "built": False}
            continue
        start = time.perf_counter()
        ct = k_translate(g, g.facts, known_false, compact=compact)
        seconds = time.perf_counter() - start
        infer = [a for a in ct.actions if a.origin.kind == "infer"]
        out[form] = {"actions": len(ct.actions), "literals": sum(len(a.precondition) for a in ct.actions),
                     "rules": len(ct.axioms), "rule_literals": sum(len(r.body) for r in ct.axioms),
                     "inference_literals": sum(len(a.precondition) + len(a.effects) for a in infer)
                     + sum(len(r.body) for r in ct.axioms), "seconds": round(seconds, 2), "built": True}
    return out


def run_size(n: int, runs: int, folder: Path, baseline: bool) -> dict:
    from bklva.agent.contingent import AgentConfig
    from bklva.belief.state import initial_belief
    from bklva.belief.worlds import world_space
    from bklva.evaluation.contingent import run_contingent
    from bklva.pddl.ground import ground
    from bklva.pddl.reader import load_task

    d = write_problem(n, folder / f"search-row-{n}", runs)
    start = time.perf_counter()
    task, _ = load_task(d / "d.pddl", d / "p.pddl", d / "hidden.pddl")
    out = {"size": n, "log2": round(math.log2(n), 3), "read_seconds": round(time.perf_counter() - start, 2),
           "translation": translation_size(n, folder), "modes": {}}
    start = time.perf_counter()
    g = ground(task)
    out["ground_seconds"] = round(time.perf_counter() - start, 2)
    start = time.perf_counter()
    initial_belief(g)  # built once per clause set and kept: the runs below share it
    out["belief_seconds"] = round(time.perf_counter() - start, 2)
    out["clauses"], out["uncertain"] = len(g.clauses), len(g.uncertain)
    out["worlds"] = world_space(g.uncertain, g.clauses).count  # the belief's own space, kept: no second build
    modes = [("informative", AgentConfig())] + ([("as hoped", AgentConfig(choose_tests=False))] if baseline else [])
    for mode, cfg in modes:
        start = time.perf_counter()
        records = run_contingent(task, agent=cfg)
        out["modes"][mode] = {
            "runs": len(records), "solved": sum(r.solved for r in records),
            "verified": sum(r.verified == "ok" for r in records),
            "tests": [r.sensing for r in records], "actions": [r.executed for r in records],
            "calls": [r.planner_calls for r in records],
            "planning_seconds": [round(r.planning_seconds, 3) for r in records],
            "seconds": round(time.perf_counter() - start, 2),
        }
    return out


def _mean(xs) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def _row(r: dict) -> str:
    t = r["modes"]["informative"]
    h = r["modes"].get("as hoped")
    hoped = (f"{_mean(h['tests']):.1f} | {max(h['tests'])} | {h['solved']}/{h['runs']}" if h else "- | - | -")
    return (f"| {r['size']} | {r['log2']:.2f} | {t['runs']} | {t['solved']} | {_mean(t['tests']):.1f} | "
            f"{max(t['tests'])} | {_mean(t['tests']) / r['log2']:.2f} | {_mean(t['actions']):.1f} | "
            f"{_mean(t['calls']):.1f} | {_mean(t['planning_seconds']):.2f} | {r.get('belief_seconds', '-')} | {hoped} |")


def _num(x) -> str:
    return "-" if x is None else f"{x:,}"


def _translation_row(n: int, tr: dict) -> str:
    d, c = tr["direct"], tr["compact"]
    built = d.get("built", True)
    direct = (f"{_num(d['actions'])} | {_num(d['literals'])} | {_num(d['inference_literals'])} | {d['seconds']}"
              if built else f"- | - | {_num(d['inference_literals'])} (counted) | -")
    return (f"| {n} | {direct} | {_num(c['actions'])} | {_num(c['literals'])} | {_num(c['rules'])} | "
            f"{_num(c['rule_literals'])} | {_num(c['inference_literals'])} | {c['seconds']} | "
            f"{d['inference_literals'] / c['inference_literals']:.1f} |")


def markdown(results: list[dict], meta: dict, translations: dict[int, dict] | None = None) -> str:
    doc = __doc__.replace("``", "`")
    lines = [
        "# Tests chosen by information: a binary search over N points",
        "",
        "Written by `benchmarks/test_choice.py` from real closed-loop runs of the bklva agent. "
        + doc.split("\n\n")[1].replace("\n", " "),
        "",
        "- *informative*: " + doc.split("* *informative*: ")[1].split("\n* ")[0].replace("\n  ", " ").strip(),
        "- *as hoped*: " + doc.split("* *as hoped*: ")[1].split("\n\n")[0].replace("\n  ", " ").strip(),
        "",
        f"- Command (from the repository root): `{meta['command']}`",
        f"- Date: {meta['date']}; code: bklva {meta['revision']}; {meta['seconds']} s in all"
        + (f"; K-translation sizes {meta['translation_sizes']}" if meta.get("translation_sizes") else ""),
        f"- Machine: {meta['machine']} (shared with other work: seconds are noisy)"
        + (f"; load average {meta['load']}" if meta.get("load") else ""),
        f"- Hidden worlds: {meta['runs']} per size (every point where N is smaller), the secret spread evenly "
        f"over the row; every run verified by the independent replay; *as hoped* run up to N = "
        f"{meta['baseline_max']} (it makes a planner call per test)",
    ]
    if meta.get("note"):
        lines.append(f"- Note: {meta['note']}")
    lines += [
        "",
        "| N | log2(N) | runs | solved | tests/run | max | tests / log2(N) | actions/run | planner calls/run "
        "| planning s/run | initial belief s | as hoped: tests/run | max | solved |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [_row(r) for r in results]
    lines += ["", "## Target (issue 26, part 3)", ""]
    at50 = [r for r in results if r["size"] == 50]
    if at50:
        t = at50[0]["modes"]["informative"]
        ok = _mean(t["tests"]) <= 8 and t["solved"] == t["runs"]
        lines.append(f"- At most 8 tests per run at 50 points: {'met' if ok else 'missed'} "
                     f"({_mean(t['tests']):.1f} tests per run, at most {max(t['tests'])}; log2(50) = 5.64).")
    else:
        lines.append("- At most 8 tests per run at 50 points: not measured in this run (N = 50 not among the sizes).")
    ratio = max(_mean(r["modes"]["informative"]["tests"]) / r["log2"] for r in results)
    lines.append(f"- Tests per run against log2(N): at most {ratio:.2f} times log2(N) over N = "
                 + ", ".join(str(r["size"]) for r in results) + ".")
    lines += _translation_section(results, translations or {})
    lines += _before_section(results, meta.get("before"))
    lines += _belief_section(results, meta.get("belief_before"))
    lines += ["", "## Why N stops at " + str(results[-1]["size"]), "", _growth(results, translations or {})]
    return "\n".join(lines) + "\n"


def _translation_section(results: list[dict], extra: dict[int, dict]) -> list[str]:
    rows = {r["size"]: r["translation"] for r in results if "compact" in r.get("translation", {})}
    rows.update(extra)
    if not rows:
        return []
    return ["", "## The K-translation: before and after", "",
            "What the planner gets at the first call, from the initial knowledge. *Before*: the direct form, "
            "one inference action per clause and literal (bklva up to this page's previous version, and still "
            "for tasks whose direct form stays under `COMPACT_ABOVE` = 10,000 literals, which every bundled CLG "
            "instance does). *After*: the compact form (`bklva.compile.inference`): prefix and suffix "
            "conjunctions and disjunction chains as derived fluents shared by the clauses, one inference action "
            "per literal. *Inference literals*: the inference actions' precondition and effect literals plus the "
            "rules' body literals. Sizes past N = 128 have their direct form counted, not built.", "",
            "| N | before: actions | precondition literals | inference literals | translate s | after: actions "
            "| precondition literals | rules | rule literals | inference literals | translate s | before / after |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"] + [
        _translation_row(n, rows[n]) for n in sorted(rows)]


def _before_section(results: list[dict], before: dict | None) -> list[str]:
    if not before:
        return []
    lines = ["", "## This page before the compact translation", "",
             f"The page's previous numbers ({before['source']}), beside this run's.", "",
             "| N | tests/run, before | now | planner calls/run, before | now | planning s/run, before | now |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    now = {r["size"]: r["modes"]["informative"] for r in results}
    for row in before["rows"]:
        t = now.get(row["size"])
        cur = ((f"{_mean(t['tests']):.1f}", f"{_mean(t['calls']):.1f}", f"{_mean(t['planning_seconds']):.2f}")
               if t else ("-", "-", "-"))
        lines.append(f"| {row['size']} | {row['tests']:.1f} | {cur[0]} | {row['calls']:.1f} | {cur[1]} | "
                     f"{row['planning_seconds']:.2f} | {cur[2]} |")
    return lines


def _growth(results: list[dict], extra: dict[int, dict]) -> str:
    """Where the time goes at the largest size run, and what the translation grows with up to 1024."""
    b = results[-1]
    sizes = {r["size"]: r["translation"] for r in results if "compact" in r.get("translation", {})}
    sizes.update(extra)
    ns = sorted(sizes)
    text = []
    if len(ns) > 1:
        a, z = ns[-2], ns[-1]
        k = math.log(sizes[z]["compact"]["inference_literals"] / sizes[a]["compact"]["inference_literals"]) / math.log(z / a)
        kd = math.log(sizes[z]["direct"]["inference_literals"] / sizes[a]["direct"]["inference_literals"]) / math.log(z / a)
        text.append(f"The translation no longer stops it: its inference literals grow as N^{k:.1f} between N = {a} and "
                    f"{z} ({sizes[z]['compact']['inference_literals']:,} at N = {z}, translated in "
                    f"{sizes[z]['compact']['seconds']} s), where the direct form grows as N^{kd:.1f} "
                    f"({sizes[z]['direct']['inference_literals']:,}).")
    plan = _mean(b["modes"]["informative"]["planning_seconds"])
    text.append(f"At N = {b['size']} planning takes {plan:.2f} s per run; reading the problem takes "
                f"{b.get('read_seconds', '-')} s, grounding it {b.get('ground_seconds', '-')} s and the agent's "
                f"initial belief (`bklva.belief.worlds`: a BDD built from the grounded clauses, about N^2 / 2 of "
                f"them) {b.get('belief_seconds', '-')} s, once per size.")
    run = [r for r in results if r.get("belief_seconds")]
    if len(run) > 1 and run[-2]["belief_seconds"] > 0 and run[-1]["size"] > run[-2]["size"]:
        a, z = run[-2], run[-1]
        k = math.log(z["belief_seconds"] / a["belief_seconds"]) / math.log(z["size"] / a["size"])
        text.append(f"The belief grows as N^{k:.1f} between N = {a['size']} and {z['size']}, as the clauses do "
                    f"(N^2 / 2); N = {z['size']} is the largest size asked for (`--sizes`).")
    return " ".join(text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="test_choice.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", metavar="N,...", default=",".join(map(str, DEFAULT_SIZES)))
    p.add_argument("--translate-sizes", metavar="N,...", default=",".join(map(str, DEFAULT_TRANSLATE_SIZES)),
                   help="sizes whose K-translation is measured without running the agent (default 1024)")
    p.add_argument("--runs", metavar="N", type=int, default=DEFAULT_RUNS, help="hidden worlds per size (default 5)")
    p.add_argument("--baseline-max", metavar="N", type=int, default=DEFAULT_BASELINE_MAX,
                   help="run the tests as hoped up to this size (default 50)")
    p.add_argument("--note", metavar="TEXT", help="a sentence the page shows under how it was run")
    p.add_argument("--before", metavar="FILE", type=Path, default=DEFAULT_JSON,
                   help="an earlier --json file whose numbers the page shows as before (default: the committed "
                        "one; where that has a before of its own, that one is kept)")
    p.add_argument("--page-from", metavar="FILE", type=Path,
                   help="write the page again from an earlier --json file (no runs; translation sizes it lacks are measured)")
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT)
    p.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON)
    p.add_argument("--files", metavar="DIR", type=Path,
                   help="write the generated problems here (default: a temporary folder)")
    args = p.parse_args(argv)
    if args.page_from is not None:
        return page_from(args.page_from, args.out)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
        extra = [int(x) for x in args.translate_sizes.split(",") if x.strip()]
    except ValueError:
        p.error("--sizes and --translate-sizes expect whole numbers separated by commas")
    if not sizes or min(sizes + extra) < 2 or args.runs < 1:
        p.error("--sizes must be at least 2 and --runs at least 1")
    from bklva.evaluation.contingent import machine

    meta = {"command": command_line(), "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "machine": machine(), "revision": git_revision(), "runs": args.runs,
            "baseline_max": args.baseline_max, "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
            "before": read_before(args.before), "belief_before": read_belief_before(args.before)}
    if args.note:
        meta["note"] = args.note
    start = time.perf_counter()
    results, translations = [], {}
    with tempfile.TemporaryDirectory(prefix="bklva-tests-") as tmp:
        folder = args.files or Path(tmp)
        for n in sizes:
            r = run_size(n, args.runs, folder, n <= args.baseline_max)
            results.append(r)
            t = r["modes"]["informative"]
            print(f"N={n}: {_mean(t['tests']):.1f} tests/run ({t['solved']}/{t['runs']} solved), "
                  f"log2(N) = {r['log2']:.2f}, belief {r['belief_seconds']} s, {t['seconds']} s",
                  file=sys.stderr, flush=True)
        for n in extra:
            translations[n] = translation_size(n, folder)
            print(f"N={n}: translated in {translations[n]['compact']['seconds']} s", file=sys.stderr, flush=True)
    meta["seconds"] = round(time.perf_counter() - start, 1)
    for path in (args.json, args.out):
        path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"meta": meta, "results": results, "translations": {str(n): t for n, t in translations.items()}}
    write_atomic(args.json, json.dumps(doc, indent=1) + "\n", "the runs (--json)")
    write_atomic(args.out, markdown(results, meta, translations), "the page (--out)")
    print(f"test_choice.py: page {shown_path(args.out)}", file=sys.stderr)
    ok = all(m["solved"] == m["runs"] for r in results for m in r["modes"].values())
    return EXIT_OK if ok else EXIT_UNSOLVED


def read_before(path: Path) -> dict | None:
    """The numbers of an earlier --json file to show as before (its own before, where it keeps one)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if doc.get("meta", {}).get("before"):
        return doc["meta"]["before"]
    meta = doc.get("meta", {})
    rows = []
    for r in doc.get("results", ()):
        t = r["modes"]["informative"]
        rows.append({"size": r["size"], "tests": _mean(t["tests"]), "calls": _mean(t["calls"]),
                     "planning_seconds": _mean(t["planning_seconds"]), "translation": r.get("translation")})
    return {"source": f"{meta.get('date', '?')}, bklva {meta.get('revision', '?')}", "rows": rows}


def read_belief_before(path: Path) -> dict | None:
    """The initial-belief seconds per size of an earlier --json file, to show as before (its own
    such before, where it keeps one)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    meta = doc.get("meta", {})
    if meta.get("belief_before"):
        return meta["belief_before"]
    rows = [{"size": r["size"], "belief_seconds": r["belief_seconds"]}
            for r in doc.get("results", ()) if r.get("belief_seconds") is not None]
    if not rows:
        return None
    return {"source": f"{meta.get('date', '?')}, bklva {meta.get('revision', '?')}, load average "
                      f"{meta.get('load', '?')}", "rows": rows}


def _belief_section(results: list[dict], before: dict | None) -> list[str]:
    if not before:
        return []
    lines = ["", "## The initial belief: before and after", "",
             "Seconds to build the agent's initial belief (`bklva.belief.state.initial_belief`: the worlds the "
             "grounded clauses allow, as a BDD), once per size. *Before*: " + before["source"] + ". *Now*: this "
             "run. The atoms the clauses define as a disjunction of others (a test's answer, of the points "
             "before it) are now placed right after their inputs in the BDD's variable order, and the clauses "
             "on one such atom are conjoined as a balanced tree (`bklva.belief.worlds`).", "",
             "| N | uncertain atoms | clauses | worlds | before s | now s | before / now |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    old = {row["size"]: row["belief_seconds"] for row in before["rows"]}
    for r in results:
        b, now = old.get(r["size"]), r.get("belief_seconds")
        ratio = f"{b / now:.1f}" if b and now else "-"
        lines.append(f"| {r['size']} | {_num(r.get('uncertain'))} | {_num(r.get('clauses'))} | "
                     f"{_num(r.get('worlds'))} | {'-' if b is None else b} | {'-' if now is None else now} | {ratio} |")
    return lines


def page_from(path: Path, out: Path) -> int:
    """The page again from ``path`` (a --json file); translation sizes it lacks are measured and stored."""
    try:
        doc = json.loads(path.read_text())
        meta, results = doc["meta"], doc["results"]
    except (OSError, ValueError, KeyError) as exc:
        print(f"test_choice.py: error: cannot read {shown_path(path)}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    translations = {int(n): t for n, t in doc.get("translations", {}).items()}
    if any("compact" not in r.get("translation", {}) for r in results):
        with tempfile.TemporaryDirectory(prefix="bklva-tests-") as tmp:
            for r in results:
                if "compact" not in r.get("translation", {}):
                    r["translation"] = translation_size(r["size"], Path(tmp))
        meta["translation_sizes"] = (f"measured by `python benchmarks/test_choice.py --page-from {shown_path(path)}` "
                                     f"at bklva {git_revision()}")
        doc.update(meta=meta, results=results)
        write_atomic(path, json.dumps(doc, indent=1) + "\n", "the runs (--page-from)")
    write_atomic(out, markdown(results, meta, translations), "the page (--out)")
    print(f"test_choice.py: page {shown_path(out)} written from {shown_path(path)}", file=sys.stderr)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
