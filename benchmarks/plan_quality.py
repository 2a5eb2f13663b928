"""Where the bklva agent's executed actions go on the CLG benchmarks, family by family.

For each instance the agent runs closed-loop against its first hidden worlds (10 by
default), and every run is taken apart by replaying it through the exact belief:

* **physical** actions (everything but sensing) and **sensing** actions;
* **hindsight optimum**: the fewest physical actions that reach the goal with the hidden
  world known (Fast Downward's A* with h_max, optimal, on the K-translation of the true
  world; no sensing is needed there) - the floor no agent that must discover the world
  can go under;
* **detour**: physical actions beyond that optimum, spent because the agent did not know
  the world (a wrong optimistic assumption sent it the wrong way, or it had to go and look);
* **wrong assumptions**: sensing results that contradicted the outcome the plan assumed
  (each one is a replan);
* **re-sensing / inferable sensing**: sensing of an atom whose value the exact belief
  already held when the action ran (through an observation's consequences under the
  problem's clauses, which the K-translation's literal knowledge had lost): an action a
  better inference would have saved.

Several agent configurations run on the same worlds in one invocation (so their seconds
compare): *before* (the agent as it was: lama-first, no clause tracking, no early sensing,
every assumed outcome alike), *sense early* (lama-first with early sensing, the first round
of this work), *after* (the current defaults: early sensing, sensing on the way and the
weighted A* search), and unless ``--no-variants`` the defaults less one part (*on the way,
lama-first*, *wastar alone*) or with ``track_clauses`` (*tracking*), and for each of
``--weights`` the defaults with that assumption weight. The page
(``docs/plan-quality.md``) puts the per-instance means side by side; with ``--clg-before`` / ``--clg-after``
(``benchmarks/clg.py --json`` files, all hidden worlds) it also writes the comparison with
LW1's published numbers.

    python benchmarks/plan_quality.py                    # first 10 worlds per instance
    python benchmarks/plan_quality.py --only doors --runs 3 --out /tmp/doors.md
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from datetime import datetime
from pathlib import Path

from _page import add_force, check_partial, command_line, shown_path
from clg import DEFAULT_CLG, git_revision, instances_or_why, loadavg  # the same instances and revision line as clg.py

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "plan-quality.md"
DEFAULT_RUNS = 10
HINDSIGHT_SECONDS = 20.0
EXIT_OK, EXIT_UNSOLVED, EXIT_USAGE = 0, 1, 2

# LW1 (Bonet & Geffner, AAAI 2014) as issue 17 quotes it. ``published``: mean executed actions per
# run over every hidden world, its own encodings (sensing attached to moves), from the results
# file of its public repository. ``first10``: LW1 run on its own encodings with bklva's Fast
# Downward configuration, first 10 hidden worlds, physical actions (its encodings' counts are
# close to physical actions).
LW1_PUBLISHED = {"doors/doors5": 11.4, "doors/doors7": 20.4, "wumpus/wumpus05": 16.25, "wumpus/wumpus07": 23.8,
                 "clog/clog5": 19.5, "clog/clog7": 17.75, "unix/unix1": 11.75, "unix/unix2": 23.25}
LW1_FIRST10 = {"colorballs/colorballs-02-2": 9.5, "colorballs/colorballs-03-1": 10.2,
               "colorballs/colorballs-03-2": 10.2, "colorballs/colorballs-04-1": 8.2, "ebtcs/ebtcs-10": 1.0,
               "wumpus/wumpus05": 15.0, "doors/doors5": 9.0, "clog/clog7": 20.3}


# What the diagnosis table shows per family, read from the runs' action logs (the numbers are in
# the tables, which the runs write).
FAMILY_NOTES = {
    "clog": "trucks and planes carry packages whose starting office is unknown; the agent senses where a "
            "package is only once it stands there, so a wrong optimistic guess costs a small detour (a "
            "vehicle sent to the wrong office). The weighted A*'s shorter plans under the same assumptions save "
            "most of what is left: physical actions are within 0.1 of the hindsight optimum on the first 10 "
            "worlds. Tracking the package clauses (which actions change) made the optimistic planner guess "
            "worse on clog7 in the first round of this work, which is why it is off by default.",
    "colorballs": "balls lie in unknown cells of a grid and their colours are unknown. The agent walks to "
                  "the cell it assumes holds a ball and looks; a wrong guess means walking on to the next "
                  "candidate. Before this work the plans also carried a ball toward the bin of the colour "
                  "they assumed before looking at its colour (the look can be done anywhere while holding "
                  "it): moving sensing as early as it commutes removed those moves. lama-first's own plans "
                  "carried one ball to its bin and came back for a second that lay in the same cell; the "
                  "weighted A* finds the shorter plans (colorballs-04-1: 10.7 -> 8.3 physical actions on the "
                  "first 10 worlds), and sensing on the way looks into the cells the agent walks through "
                  "where a ball there would show the plan's guess wrong (colorballs-03-2 with lama-first: "
                  "11.2 -> 9.6). What is left of the detour is the search itself: the optimistic planner "
                  "tries the candidate cells in the order its search meets them, whatever their odds, and on "
                  "colorballs-04-1 two of the first 10 worlds (14 and 17 physical actions against optima of 4 "
                  "and 7) hold almost all of the remaining 0.1 gap to LW1; ordering the candidates by their "
                  "share of the belief's worlds and their distance would close it.",
    "doors": "each column of the grid has one open door at an unknown row; the agent senses doors as it "
             "walks. Physical actions are close to the hindsight optimum and below LW1's published means over "
             "all worlds; the extra actions are the sensing itself, about one per closed door tried, which "
             "LW1's encoding attaches to moves (bklva's reading of LW1's dialect does the same: "
             "`docs/hidden-causes.md`). Nothing on this page changes the doors plans: every observation that "
             "could tell the plan lost is already the next action of the plan.",
    "ebtcs": "one of n packages holds the bomb. Physical actions equal the hindsight optimum (this CLG file "
             "starts with the toilet clogged: flush, then dunk; LW1's own encoding needs only the dunk, so "
             "its 1.0 cannot be reached on this file). Sensing is at its least too: with the bomb equally "
             "likely in each package and one package sensed per action, a search that stops at the bomb and "
             "infers the last package needs (n-1)(n+2)/(2n) sensing actions in expectation, 5.4 for n = 10 "
             "and 15.5 for n = 30 - exactly bklva's means over all hidden worlds. Each wrong guess is also a "
             "replan.",
    "localize": "the agent does not know where it is and senses walls; physical actions are close to the "
                "hindsight optimum (within 0.3 on the first 10 worlds). The world-tagged translation plans "
                "these; its plans already sense the walls at every step where the outcome matters, so nothing on "
                "this page changes them.",
    "unix": "the file is in one unknown directory; the hindsight optimum goes straight to it, any agent has "
            "to look. The detour is that search (bklva is below LW1's published means here). The only "
            "observation is whether the file is in the directory the agent stands in, and the plan already "
            "makes it in every directory it enters, so there is nothing more to sense on the way; the order of "
            "the search is the planner's, the same under both searches.",
    "wumpus": "the largest detours, and the family sensing on the way is for. The optimistic planner walks "
              "the shortest path toward the gold and assumes that the observations at its end (no stench, no "
              "breeze) clear the last cells; without sensing on the way, when they do not it walks back to "
              "try another route. Played forward over the belief's worlds, the first plan fails in most of "
              "them, and a smell or a feel on the way shows it in some: the agent now "
              "senses there (wumpus07 over all 32 hidden worlds: 27.1 -> 23.4 physical actions, below LW1's "
              "published 23.8, with more replans). On wumpus05 the gap to LW1 is 2 physical actions on the "
              "first 10 worlds (17.0 vs 15.0): LW1 senses stench and breeze with every move at no cost, so "
              "every observation that shows a cell safe is there to plan a shorter route with; here an "
              "observation costs an action, and the rule senses only where an outcome shows the current plan "
              "lost, not where it would open a shorter one. Sensing every unknown cell on arrival, as LW1 "
              "does, was tried while choosing the rule: it walks less on wumpus05 but executes more "
              "actions in all on wumpus07. What would close it: value of information over the plans an outcome makes possible "
              "(plan under each outcome, compare), which costs a planner call per candidate and outcome.",
}


# --------------------------------------------------------------------------- worker side

def hindsight_optimum(gtask, world) -> int | None:
    """Fewest physical actions to the goal with ``world`` (hidden atoms) known; None past the limit."""
    from bklva.compile.ktranslate import k_translate
    from bklva.planners.fast_downward import FastDownward, FastDownwardConfig

    state = gtask.initial_state(world)
    ct = k_translate(gtask, state, frozenset(gtask.fluents) - state)
    result = FastDownward(FastDownwardConfig(alias=None, search="astar(hmax())",
                                             time_limit=HINDSIGHT_SECONDS)).plan(ct)
    if not result.solved:
        return None
    return sum(1 for n in result.plan if ct.action_named(n).origin.kind == "act")


def analyse(gtask, reference, world, record, optimum: int | None) -> dict:
    """Take one run apart by replaying its actions through the exact belief."""
    belief = reference
    resensed = wrong = 0
    for a in record.actions:
        action = gtask.by_name[a["action"]]
        if action.observe is None:
            belief = belief.progress(action)
            continue
        if belief.worlds is not None and belief.value(action.observe) is not None:
            resensed += 1
        if a["expected"] is not None and a["value"] != a["expected"]:
            wrong += 1
        belief = belief.observe(action.observe, a["value"])
    physical = record.executed - record.sensing
    return {
        "world": record.world, "solved": record.solved, "actions": record.executed, "physical": physical,
        "sensing": record.sensing, "resensed": resensed, "wrong": wrong, "calls": record.planner_calls,
        "optimum": optimum, "detour": None if optimum is None else physical - optimum,
        "planning_seconds": record.planning_seconds,
    }


# The agent before issue 17, and as the last session left it: lama-first, no sensing on the way.
BEFORE = {"track_clauses": False, "sense_early": False, "sense_on_the_way": False, "assumption_weight": 0.0,
          "sensing_cost": 1.0, "alias": "lama-first"}
SENSE_EARLY = {"sense_on_the_way": False, "alias": "lama-first"}


def run_instance(name: str, folder: str, runs: int, configs: dict[str, dict]) -> dict:
    """Every configuration (label -> AgentConfig fields) on the same worlds, one after the other."""
    from bklva.agent.contingent import AgentConfig
    from bklva.belief.state import initial_belief
    from bklva.evaluation.contingent import hidden_worlds, run_contingent
    from bklva.pddl.ground import ground
    from bklva.pddl.reader import load_task
    from bklva.planners.fast_downward import FastDownwardConfig

    start = time.perf_counter()
    d = Path(folder)
    hidden = d / "hidden.pddl"
    out = {"instance": name, "error": None, "variants": {}}
    try:
        task, _ = load_task(d / "d.pddl", d / "p.pddl", hidden if hidden.exists() else None)
        gtask = ground(task)
        worlds = hidden_worlds(task, gtask, runs, 0)
        reference = initial_belief(gtask)
        optima = [hindsight_optimum(gtask, w) for w in worlds]
        for label, fields in configs.items():
            fields = dict(fields)
            search, alias = fields.pop("search", None), fields.pop("alias", None)
            planner = (FastDownwardConfig(alias=alias) if alias is not None
                       else None if search is None else FastDownwardConfig(alias=None, search=search))
            records = run_contingent(task, runs=runs, seed=0, agent=AgentConfig(**fields), planner=planner)
            out["variants"][label] = [analyse(gtask, reference, w, r, o) for w, r, o in zip(worlds, records, optima)]
        out["sampled"] = not task.problem.hidden
    except Exception as exc:  # one broken instance is reported, not a crash of the whole script
        out["error"] = f"{type(exc).__name__}: {exc}"
    out["seconds"] = round(time.perf_counter() - start, 1)
    return out


# --------------------------------------------------------------------------- page

CONFIG_TEXT = {
    "before": "the agent as it was before this work: lama-first, no clause tracking, sensing where the plan "
              "puts it, every assumed outcome alike",
    "sense early": "lama-first, sensing moved as early as it commutes with the plan's actions before it (the "
                   "defaults of the first round of this work)",
    "after": "the current defaults: sensing early, sensing on the way (`bklva.agent.lookahead`: an observation "
             "the plan does not ask for, made where one of its outcomes would show the plan lost in most of the "
             "belief's worlds left with it and that saves more walking, in expectation, than it costs), and Fast "
             "Downward's lazy weighted A* (w=2, lama-first's heuristics, the task's own costs: "
             "`bklva.agent.contingent.WASTAR_SEARCH`) in place of lama-first, and its A* (w=1, "
             "`ASTAR_SEARCH`) on a belief of at most two worlds, where the plan is executed whole",
    "no near-certain A*": "the defaults with the weighted A* on every belief, however few its worlds "
                          "(`AgentConfig(near_certain=False)`: the defaults before the near-certain A*)",
    "on the way, lama-first": "the defaults with lama-first in place of the weighted A* (`--alias lama-first`)",
    "wastar alone": "the defaults without sensing on the way (the weighted A* and sensing early)",
    "tracking": "the defaults, and inference through clauses over changed atoms while the exact belief says "
                "they hold (a library option)",
}
for _w in range(0, 100):
    CONFIG_TEXT[f"weight {_w}"] = (f"the defaults, and assumed sensing outcomes cost {_w} actions per bit of surprise "
                                   f"over the belief's worlds, planned by the cost-aware search "
                                   f"(`--assumption-weight {_w}`)")
KEYS = ("actions", "physical", "sensing", "resensed", "wrong", "calls", "optimum", "detour")


def means(runs: list[dict]) -> dict:
    m = {}
    for k in KEYS:
        vals = [x[k] for x in runs if x[k] is not None]
        m[k] = sum(vals) / len(vals) if vals else None
    m["solved"] = sum(x["solved"] for x in runs)
    m["n"] = len(runs)
    m["planning_seconds"] = sum(x["planning_seconds"] for x in runs) / len(runs) if runs else 0.0
    return m


def fmt(v, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def diagnosis_table(results: list[dict], label: str) -> list[str]:
    lines = ["| instance | runs | solved | actions | physical | hindsight optimum | detour | sensing "
             "| wrong assumptions | inferable sensing | planner calls |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        if r.get("error"):
            lines.append(f"| {r['instance']} | – | **error** | – | – | – | – | – | – | – | – |")
            continue
        m = means(r["variants"][label])
        mark = "" if m["solved"] == m["n"] else "**"
        lines.append(f"| {r['instance']} | {m['n']}{' sampled' if r.get('sampled') else ''} | {mark}{m['solved']}{mark} "
                     f"| {fmt(m['actions'])} | {fmt(m['physical'])} | {fmt(m['optimum'])} | {fmt(m['detour'])} "
                     f"| {fmt(m['sensing'])} | {fmt(m['wrong'])} | {fmt(m['resensed'])} | {fmt(m['calls'])} |")
    return lines


def comparison_table(results: list[dict], labels: list[str]) -> list[str]:
    """Actions, physical actions, planner calls and planning seconds per run, per configuration."""
    head = ["instance"]
    for what in ("actions", "physical"):
        head += [f"{what} {lab}" for lab in labels]
        if what == "physical":
            head.append("LW1 physical (first 10)")
    head += [f"calls {lab}" for lab in labels] + [f"planning s/run {lab}" for lab in labels]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    totals = {lab: [0.0, 0.0, 0.0, 0.0] for lab in labels}
    count = 0
    for r in results:
        if r.get("error"):
            continue
        ms = {lab: means(r["variants"][lab]) for lab in labels}
        count += 1
        cells = [r["instance"]]
        for key in ("actions", "physical"):
            cells += [fmt(ms[lab][key]) for lab in labels]
        cells.append(fmt(LW1_FIRST10.get(r["instance"])))
        cells += [fmt(ms[lab]["calls"]) for lab in labels]
        cells += [f"{ms[lab]['planning_seconds']:.3f}" for lab in labels]
        for lab in labels:
            t = totals[lab]
            t[0] += ms[lab]["actions"]
            t[1] += ms[lab]["physical"]
            t[2] += ms[lab]["calls"]
            t[3] += ms[lab]["planning_seconds"]
        lines.append("| " + " | ".join(cells) + " |")
    if count:
        cells = [f"**sum over {count} instances**"]
        cells += [f"{totals[lab][0]:.1f}" for lab in labels] + [f"{totals[lab][1]:.1f}" for lab in labels] + [""]
        cells += [f"{totals[lab][2]:.1f}" for lab in labels] + [f"{totals[lab][3]:.3f}" for lab in labels]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def worse_lines(results: list[dict], base: str, label: str) -> list[str]:
    """Instances where ``label`` executes more actions per run than ``base``."""
    out = []
    for r in results:
        if r.get("error"):
            continue
        b, a = means(r["variants"][base]), means(r["variants"][label])
        if a["actions"] > b["actions"] + 1e-9:
            out.append(f"{r['instance']} ({b['actions']:.1f} -> {a['actions']:.1f} actions, "
                       f"physical {b['physical']:.1f} -> {a['physical']:.1f}, sensing {b['sensing']:.1f} -> {a['sensing']:.1f})")
    return out


def all_worlds_note(name: str, all_worlds: dict) -> str:
    if name not in all_worlds:
        return ""
    b, a = all_worlds[name]
    return (f" - over all {a['runs']} hidden worlds (table above): {b['mean_executed']:.1f} -> "
            f"{a['mean_executed']:.1f} actions, {b['mean_planner_calls']:.1f} -> {a['mean_planner_calls']:.1f} "
            "planner calls")


def targets(results: list[dict], labels: list[str], all_worlds: dict, causes: dict | None = None) -> list[str]:
    """The issue's targets, each read off the runs above (``causes``: ``benchmarks/hidden_causes.py``'s JSON)."""
    out = []
    if causes:
        worst = max(max(r["modes"]["together"]["actions"]) for r in causes["results"])
        apart = max(sum(r["modes"]["apart"]["actions"]) / len(r["modes"]["apart"]["actions"]) for r in causes["results"])
        sizes = ", ".join(str(r["size"]) for r in causes["results"])
        out.append(f"- One observation identifying which of N hidden causes holds (`docs/hidden-causes.md`, "
                   f"`{causes['meta']['command']}`): at most {worst} actions in any run at N = {sizes} "
                   f"(target about 2: {'met' if worst <= 2 else 'missed'}); sensing the N models one action each "
                   f"takes up to {apart:.1f} actions per run.")
    if all_worlds:
        runs = sum(a["runs"] for _, a in all_worlds.values())
        solved = sum(a["solved"] for _, a in all_worlds.values())
        out.append(f"- Coverage, all hidden worlds, every run verified by the independent replay: {solved}/{runs}.")
        more = [f"{n} ({b['mean_executed']:.1f} -> {a['mean_executed']:.1f})" for n, (b, a) in all_worlds.items()
                if a["mean_executed"] > b["mean_executed"] + 1e-9]
        out.append("- Instances whose mean actions grew (all hidden worlds): " + (", ".join(more) or "none") + ".")
        fewer = [f"{n} ({b['mean_executed']:.1f} -> {a['mean_executed']:.1f})" for n, (b, a) in all_worlds.items()
                 if a["mean_executed"] < b["mean_executed"] - 1e-9]
        same = [n for n, (b, a) in all_worlds.items() if abs(a["mean_executed"] - b["mean_executed"]) <= 1e-9]
        out.append("- Instances with fewer actions per run than before (all hidden worlds): " + (", ".join(fewer) or "none")
                   + "; the same on: " + (", ".join(same) or "none") + " (why, family by family below).")
        pm, px = [], []
        for n, (b, a) in all_worlds.items():
            if n in LW1_PUBLISHED:
                phys = a["mean_executed"] - a["mean_sensing"]
                (pm if phys <= LW1_PUBLISHED[n] + 1e-9 else px).append(f"{n} ({phys:.1f} vs {LW1_PUBLISHED[n]:.2f})")
        out.append("- Physical actions (all hidden worlds) at most LW1's published means: met on " + (", ".join(pm) or "none")
                   + "; missed on " + (", ".join(px) or "none") + ".")
        calls = [f"{n} ({b['mean_planner_calls']:.3f} -> {a['mean_planner_calls']:.3f})"
                 for n, (b, a) in all_worlds.items() if a["mean_planner_calls"] > b["mean_planner_calls"] + 1e-9]
        out.append("- Instances whose mean planner calls grew (all hidden worlds): " + (", ".join(calls) or "none") + ".")
    if "before" in labels and "after" in labels:
        def total(lab):
            return sum(means(r["variants"][lab])["planning_seconds"] for r in results if not r.get("error"))

        tb, ta = total("before"), total("after")
        if tb:
            out.append(f"- Planning seconds per run, summed over the instances, same invocation: before {tb:.3f}, "
                       f"after {ta:.3f} ({ta / tb:.2f}x; the target is at most 2x).")
        met, missed = [], []
        for r in results:
            lw = LW1_FIRST10.get(r["instance"])
            if r.get("error") or lw is None:
                continue
            phys = means(r["variants"]["after"])["physical"]
            (met if phys <= lw + 1e-9 else missed).append(f"{r['instance']} ({phys:.1f} vs {lw:.1f})")
        out.append("- Physical actions at most LW1's (first 10 worlds), met: " + (", ".join(met) or "none") + ".")
        out.append("- ... missed: " + (", ".join(missed) or "none") + "; why, and what would close the gap, family "
                   "by family below.")
        for lab in labels:
            if lab in ("before", "after"):
                continue
            met = [r["instance"] for r in results if not r.get("error") and r["instance"] in LW1_FIRST10
                   and means(r["variants"][lab])["physical"] <= LW1_FIRST10[r["instance"]] + 1e-9]
            out.append(f"- With *{lab}*, physical actions at most LW1's on: " + (", ".join(met) or "none") + ".")
    return out


def lw1_table(clg_before: dict | None, clg_after: dict | None) -> list[str]:
    """All hidden worlds (benchmarks/clg.py), bklva before/after beside LW1's published means."""
    def by(doc):
        return {r["instance"]: r["summary"] for r in doc["instances"] if not r.get("error")} if doc else {}

    b, a = by(clg_before), by(clg_after)
    names = list(a or b)
    lines = ["| instance | worlds | solved before | after | actions before | after | LW1 (published) "
             "| after / LW1 | physical before | after | planner calls before | after "
             "| planning s/run before | after |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in names:
        sb, sa = b.get(n), a.get(n)
        lw = LW1_PUBLISHED.get(n)

        def cell(s, key, digits=1):
            return "–" if s is None else f"{s[key]:.{digits}f}"

        def phys(s):
            return "–" if s is None else f"{s['mean_executed'] - s['mean_sensing']:.1f}"

        ratio = f"{sa['mean_executed'] / lw:.2f}" if sa and lw else "–"
        runs = (sa or sb)["runs"]
        lines.append(f"| {n} | {runs} | {'–' if sb is None else sb['solved']} | {'–' if sa is None else sa['solved']} "
                     f"| {cell(sb, 'mean_executed')} | {cell(sa, 'mean_executed')} | {fmt(lw, 2)} | {ratio} "
                     f"| {phys(sb)} | {phys(sa)} | {cell(sb, 'mean_planner_calls')} | {cell(sa, 'mean_planner_calls')} "
                     f"| {cell(sb, 'mean_planning_seconds', 3)} | {cell(sa, 'mean_planning_seconds', 3)} |")
    return lines


def markdown(results: list[dict], meta: dict, clg_before, clg_after, causes: dict | None = None,
             page_from: str | None = None) -> str:
    labels = list(meta["configs"])
    lines = [
        "# Plan quality: where the executed actions go",
        "",
        "Written by `benchmarks/plan_quality.py` from real closed-loop runs of the bklva agent on the CLG "
        "benchmarks. Each run is replayed through the exact belief and set against the *hindsight optimum*: "
        "the fewest physical actions that reach the goal when the hidden world is known (optimal search, A* "
        "with h_max). Columns are means per run:",
        "",
        "- *physical*: executed actions that are not sensing; *detour*: physical minus the hindsight optimum "
        "(the price of not knowing the world: going to look, or going the wrong way on an optimistic guess);",
        "- *wrong assumptions*: observations that contradicted the outcome the plan assumed (each one a replan);",
        "- *inferable sensing*: sensing of an atom whose value the exact belief already held at that moment "
        "(an action a better inference would have saved).",
        "",
        "Configurations, each run on the same worlds in this one invocation (so their seconds compare):",
        "",
        *[f"- *{lab}*: {CONFIG_TEXT.get(lab, lab)}"
          + (f" (`AgentConfig({', '.join(f'{k}={v!r}' for k, v in fields.items() if k not in ('search', 'alias'))})`"
             + (f", Fast Downward `{fields['alias']}`" if "alias" in fields else "") + ")"
             if any(k not in ("search", "alias") for k in fields) else "")
          for lab, fields in meta["configs"].items()],
        "",
        f"- Command (from the repository root): `{meta['command']}`",
        f"- Date: {meta['date']}; code: bklva {meta.get('revision') or '(revision unknown)'}; "
        f"{meta.get('seconds', 0):.0f} s in all",
        f"- Worlds: the first {meta['runs']} hidden worlds of each instance (sampled from the initial belief, "
        "seed 0, where an instance has none)",
        f"- Machine: {meta['machine']}, shared with other work (2 shared cores, loaded): seconds are noisy",
        *([f"- Load average (`os.getloadavg()`, 1/5/15 min) at the start: {' / '.join(map(str, meta['loadavg']['start']))}"
           f"; at the end: {' / '.join(map(str, meta['loadavg']['end']))}"] if meta.get("loadavg") else []),
        *([f"- This page was written again from the run's recorded results (`python benchmarks/plan_quality.py "
           f"--page-from {page_from} ...`): the numbers are the run's"] if page_from else []),
        "",
    ]
    if clg_after is not None or clg_before is not None:
        lines += [
            "## bklva beside LW1, all hidden worlds",
            "",
            "From `benchmarks/clg.py --json` runs (every hidden world of every instance, each run verified by the "
            "independent replay): *before* is the code before the plan-quality work, *after* the current default. "
            "*LW1 (published)* is the mean executed actions per run from the results file of LW1's public "
            "repository (`bonetblai/cp2fsc-and-replanner`, branch `pure-lw1`, `results.hpc-as/results.txt`, FF "
            "as its classical planner, its own encodings, where sensing is attached to moves: its counts are "
            "close to bklva's *physical* column), as issue 17 quotes them. bklva's *actions* count every action, "
            "sensing included. The two runs were made at different times on a shared machine: compare their "
            "seconds with care (the same-invocation comparison below is the fair one).",
            "",
            *lw1_table(clg_before, clg_after),
            "",
        ]
        for label, doc in (("before", clg_before), ("after", clg_after)):
            if doc:
                m = doc["meta"]
                lines.append(f"- *{label}*: `{m['command']}` at bklva {m.get('revision') or '?'}, {m['date']}, "
                             f"{m['workers']} worker(s), {m['total_seconds']:.0f} s in all")
        lines.append("")
    lines += [
        f"## Configurations side by side, first {meta['runs']} worlds",
        "",
        "*LW1 physical (first 10)* is LW1 on its own encodings with bklva's Fast Downward configuration, "
        "first 10 hidden worlds, as issue 17 reports it (where it was measured).",
        "",
        *comparison_table(results, labels),
        "",
    ]
    all_worlds = {}
    if clg_before and clg_after:
        b = {r["instance"]: r["summary"] for r in clg_before["instances"] if not r.get("error")}
        a = {r["instance"]: r["summary"] for r in clg_after["instances"] if not r.get("error")}
        all_worlds = {n: (b[n], a[n]) for n in a if n in b}
    for lab in labels[1:]:
        worse = worse_lines(results, labels[0], lab)
        if lab == "after" and all_worlds:
            worse = [w + all_worlds_note(w.split(" ")[0], all_worlds) for w in worse]
        lines.append(f"- *{lab}* executes more actions than *{labels[0]}* on: " + ("; ".join(worse) if worse else "none"))
    lines.append("")
    lines += ["## Targets (issue 17)", "", *targets(results, labels, all_worlds, causes), ""]
    for lab in labels:
        lines += [f"## Diagnosis: {lab}", "", *diagnosis_table(results, lab), ""]
    lines += ["## Where the actions go, family by family", "",
              "Every bundled instance's belief is enumerated here (at most 6,048 worlds). Past the limit on worlds "
              "the agent keeps it exactly part by part, or as known literals: what each costs is on "
              "[docs/belief-tracking.md](belief-tracking.md); sensing together as LW1 does, on "
              "[docs/hidden-causes.md](hidden-causes.md).", ""]
    for family in dict.fromkeys(r["instance"].split("/")[0] for r in results):
        if family in FAMILY_NOTES:
            lines += [f"- **{family}**: {FAMILY_NOTES[family]}", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- driver

def load_json(path: Path | None, what: str):
    if path is None:
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"plan_quality.py: error: cannot read {what} {path}: {exc}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="plan_quality.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--clg", metavar="DIR", type=Path, default=DEFAULT_CLG)
    p.add_argument("--out", metavar="FILE", type=Path, default=DEFAULT_OUT)
    p.add_argument("--json", metavar="FILE", type=Path, help="also write every run's numbers as JSON")
    p.add_argument("--runs", metavar="N", type=int, default=DEFAULT_RUNS, help="worlds per instance (default 10)")
    p.add_argument("--only", metavar="SUBSTRING")
    p.add_argument("--workers", metavar="N", type=int, default=1, choices=(1, 2))
    p.add_argument("--weights", metavar="W,...", default="4",
                   help="assumption weights to run besides the defaults (comma-separated; '' for none; default 4)")
    p.add_argument("--no-variants", dest="variants", action="store_false",
                   help="run only before, sense early, after (and --weights): leave out the defaults less one part")
    p.add_argument("--clg-before", metavar="FILE", type=Path, help="benchmarks/clg.py --json from before")
    p.add_argument("--clg-after", metavar="FILE", type=Path, help="benchmarks/clg.py --json from now")
    p.add_argument("--page-from", metavar="FILE", type=Path,
                   help="write the page from an earlier --json instead of running")
    p.add_argument("--hidden-causes", metavar="FILE", type=Path, default=REPO / "docs" / "data" / "hidden-causes.json",
                   help="benchmarks/hidden_causes.py's JSON, for its target line (default: docs/data/hidden-causes.json "
                        "where it exists)")
    add_force(p)
    args = p.parse_args(argv)
    check_partial(p, args, [o for o, partial in (("--only", args.only is not None), ("--runs", args.runs != DEFAULT_RUNS)) if partial], (DEFAULT_OUT,))  # quick looks stay out of docs
    if args.runs < 1:
        p.error("--runs must be at least 1")
    try:
        weights = [float(w) for w in args.weights.split(",") if w.strip()]
    except ValueError:
        p.error(f"--weights expects numbers separated by commas, got {args.weights!r}")
    if any(not (w >= 0) for w in weights):
        p.error("--weights must be numbers of at least 0")
    clg_before, clg_after = load_json(args.clg_before, "--clg-before"), load_json(args.clg_after, "--clg-after")
    if args.page_from:
        doc = load_json(args.page_from, "--page-from")
        results, meta = doc["results"], doc["meta"]
    else:
        instances, why = instances_or_why(args.clg, args.only)
        if why:
            print(f"plan_quality.py: error: {why}", file=sys.stderr)
            return EXIT_USAGE
        from bklva.evaluation.contingent import machine

        configs = {"before": dict(BEFORE), "sense early": dict(SENSE_EARLY), "after": {}}
        if args.variants:
            configs.update({"no near-certain A*": {"near_certain": False}, "on the way, lama-first": {"alias": "lama-first"},
                            "wastar alone": {"sense_on_the_way": False}, "tracking": {"track_clauses": True}})
        for w in weights:
            configs[f"weight {w:g}"] = {"assumption_weight": w}
        meta = {"command": command_line(), "date": datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
                "machine": machine(), "revision": git_revision(), "runs": args.runs, "configs": configs,
                "loadavg": {"start": loadavg()}}
        found: dict[str, dict] = {}
        pool = ProcessPoolExecutor(max_workers=args.workers, mp_context=multiprocessing.get_context("spawn"))
        start = time.perf_counter()
        futures = {pool.submit(run_instance, n, str(f), args.runs, configs): n for n, f in instances}
        for fut in as_completed(futures):
            r = fut.result()
            found[r["instance"]] = r
            status = r["error"] or ", ".join(f"{lab} {means(v)['solved']}/{len(v)}" for lab, v in r["variants"].items())
            print(f"[{len(found)}/{len(instances)}] {r['instance']}: {status} ({r['seconds']:.0f} s, "
                  f"{time.perf_counter() - start:.0f} s elapsed)", file=sys.stderr, flush=True)
        pool.shutdown()
        results = [found[n] for n, _ in instances]
        meta["seconds"] = round(time.perf_counter() - start, 1)
        meta["loadavg"]["end"] = loadavg()
    if args.json and not args.page_from:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    causes = load_json(args.hidden_causes, "--hidden-causes") if args.hidden_causes.exists() else None
    text = markdown(results, meta, clg_before, clg_after, causes,
                    shown_path(args.page_from) if args.page_from else None)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, args.out)
    print(f"plan_quality.py: page {shown_path(args.out)}", file=sys.stderr)
    ok = all(not r.get("error") and all(x["solved"] for v in r["variants"].values() for x in v) for r in results)
    return EXIT_OK if ok else EXIT_UNSOLVED


if __name__ == "__main__":
    sys.exit(main())
