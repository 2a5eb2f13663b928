"""Closed-loop runs of a contingent problem over its hidden worlds, with records and a table."""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bklva.agent.contingent import AgentConfig, ContingentAgent, Episode, default_planner
from bklva.belief.state import DEFAULT_MAX_WORLDS, initial_belief
from bklva.belief.worlds import enumerate_worlds, iter_satisfies, sample_world
from bklva.envs.contingent import ContingentSimulator
from bklva.errors import BeliefError
from bklva.evaluation.verify import verify_run
from bklva.outputs import write_atomic
from bklva.pddl.ground import GroundTask, ground
from bklva.pddl.model import Atom, ContingentTask, Domain
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig


@dataclass(frozen=True)
class RunRecord:
    world: int
    hidden: tuple[str, ...]
    solved: bool  # the agent reached the goal AND the independent check passed
    reason: str
    verified: str  # "ok" or what the independent check found
    executed: int
    sensing: int
    planner_calls: int
    planning_seconds: float
    wall_seconds: float
    actions: tuple[dict, ...]
    calls: tuple[dict, ...]


def check_hidden_worlds(task: ContingentTask, gtask: GroundTask) -> None:
    """Refuse hidden worlds that contradict the initial belief (file and line in the message)."""
    uncertain = set(task.problem.uncertain_atoms())
    facts = task.problem.facts
    for hw in task.problem.hidden:
        extra = sorted(a for a in hw.atoms - uncertain - facts)
        if extra:
            raise BeliefError(
                f"hidden world lists {extra[0]}, which the initial belief knows to be false", path=hw.path, line=hw.line
            )
        world = hw.atoms & uncertain
        for clause in iter_satisfies(frozenset(world), task.problem.clauses):
            raise BeliefError(f"hidden world violates the initial clause {clause} (line {clause.line} of the problem)",
                              path=hw.path, line=hw.line)


def hidden_worlds(
    task: ContingentTask, gtask: GroundTask, runs: int | None, seed: int, max_worlds: int = DEFAULT_MAX_WORLDS
) -> list[frozenset[Atom]]:
    """The problem's hidden worlds (first ``runs`` of them), or ``runs`` worlds sampled from the initial belief.

    Sampling is uniform over the worlds the initial belief allows, drawn with replacement
    only when more runs are asked for than there are worlds.
    """
    if task.problem.hidden:
        check_hidden_worlds(task, gtask)
        worlds = [frozenset(hw.atoms & set(gtask.uncertain)) for hw in task.problem.hidden]
        return worlds if runs is None else worlds[:runs]  # see runs_warning: fewer worlds than asked run once each
    n = 10 if runs is None else runs
    rng = np.random.default_rng(seed)
    uncertain = frozenset(gtask.uncertain)
    options = enumerate_worlds(gtask.uncertain, gtask.clauses, max_worlds)
    if options is None:
        # Too many to enumerate: draw each world by randomised search (not exactly uniform).
        return [sample_world(gtask.uncertain, gtask.clauses, rng) for _ in range(n)]
    if not options:
        raise BeliefError("the initial belief allows no world: its clauses cannot all hold", path=task.problem.path)
    options = sorted({w & uncertain for w in options}, key=sorted)
    idx = rng.choice(len(options), size=n, replace=n > len(options))
    return [options[int(i)] for i in idx]


def runs_warning(task: ContingentTask, runs: int | None) -> str | None:
    """The warning for ``--runs N`` over more runs than the problem has hidden worlds (each runs once)."""
    n = len(task.problem.hidden)
    if runs is None or not n or runs <= n:
        return None
    where = task.problem.hidden[0].path or task.problem.path or "the problem"
    return (f"{where}: --runs {runs} asks for more runs than the {n} hidden world(s) given; "
            f"running each hidden world once ({n} run(s))")


def run_contingent(
    task: ContingentTask,
    *,
    runs: int | None = None,
    seed: int = 0,
    planner: FastDownwardConfig | None = None,
    agent: AgentConfig | None = None,
    on_run: Callable[[RunRecord], None] | None = None,
    progress: Callable[[str, int], None] | None = None,
) -> list[RunRecord]:
    """Run the agent against each hidden world; ``on_run`` sees every record as it finishes.

    ``progress(schema, n)`` hears how grounding goes on large problems (``ground``), and
    ``progress(None, n)`` that it is done, with ``n`` ground actions; then
    ``progress("translate" | "translated", kind)`` around every translation of the agent.
    """
    gtask = ground(task, progress=progress)
    if progress is not None:
        progress(None, len(gtask.actions))
    cfg = agent or AgentConfig()
    worlds = hidden_worlds(task, gtask, runs, seed, cfg.max_worlds)
    # One agent and one checking belief for all runs: enumerating the initial worlds is the
    # costly part of setting up a run (6,048 worlds for wumpus07).
    bot = ContingentAgent(gtask, FastDownward(planner or default_planner()), cfg, progress=progress)
    reference = initial_belief(gtask)
    records = []
    for i, world in enumerate(worlds):
        episode = bot.run(ContingentSimulator(gtask, world), seed=cfg.seed + i)
        rec = _record(gtask, i, world, episode, reference)
        records.append(rec)
        if on_run is not None:
            on_run(rec)
    return records


def source_call(domain: Domain, name: str) -> str:
    """The ground action ``name`` as the source domain writes it.

    A domain in LW1's dialect is read into sensing actions of bklva's own (``move-sense-coin-at``,
    with the sensing model's quantified variables as arguments); each is named here by the action
    of the domain it came from, with that action's own arguments, so that a plan validator given
    the source files can replay the record. Other domains' names are their own."""
    if domain.dialect != "lw1" or not name.startswith("("):
        return name
    parts = name[1:-1].split()
    group = domain.sensing_group(parts[0]) if parts else None
    if group is None:
        return name
    origin, n = group
    return "(" + " ".join((origin, *parts[1:1 + n])) + ")"


def _record(gtask: GroundTask, i: int, world: frozenset[Atom], ep: Episode, reference) -> RunRecord:
    verdict = verify_run(gtask, world, ep.steps, initial=reference)
    domain = gtask.source.domain

    def named(action: str) -> dict:
        source = source_call(domain, action)
        return {"action": source} if source == action else {"action": source, "bklva_action": action}

    # An entry marked free is an observation that came with the action before it (LW1 senses
    # as part of an action), not an action of its own to replay.
    actions = tuple(
        {**named(s.action), **({"observe": s.observed, "value": s.value, "expected": s.expected} if s.observed else {}),
         **({"free": True} if s.free else {})}
        for s in ep.steps
    )
    return RunRecord(
        world=i,
        hidden=tuple(sorted(str(a) for a in world)),
        solved=ep.solved and verdict.ok,
        reason=ep.reason,
        verified="ok" if verdict.ok else verdict.problem,
        executed=ep.executed,
        sensing=ep.sensing_steps,
        planner_calls=len(ep.calls),
        planning_seconds=round(ep.planning_seconds, 4),
        wall_seconds=round(ep.wall_seconds, 4),
        actions=actions,
        calls=tuple(asdict(c) for c in ep.calls),
    )


def summarize(records: list[RunRecord]) -> dict:
    n = len(records)
    if n == 0:
        return {"runs": 0, "solved": 0}

    def mean(key: str) -> float:
        return round(float(np.mean([getattr(r, key) for r in records])), 4)

    return {
        "runs": n,
        "solved": sum(r.solved for r in records),
        "mean_executed": mean("executed"),
        "mean_sensing": mean("sensing"),
        "mean_planner_calls": mean("planner_calls"),
        "mean_planning_seconds": mean("planning_seconds"),
        "mean_wall_seconds": mean("wall_seconds"),
    }


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"


class JsonRecorder:
    """Rewrites the JSON file after every run (atomically), so a killed run loses nothing finished."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.header = header
        self.records: list[RunRecord] = []
        self._write()

    def add(self, record: RunRecord) -> None:
        self.records.append(record)
        self._write()

    def _write(self) -> None:
        doc = dict(self.header)
        doc["runs"] = [asdict(r) for r in self.records]
        doc["summary"] = summarize(self.records)
        # Checked at every write (the target may have changed); a folder, a device or a
        # missing parent folder is refused, and no temporary file is left behind.
        write_atomic(self.path, json.dumps(doc, indent=1) + "\n", "the runs (--json)")


ROW_HEADER = ("world", "solved", "actions", "sensing", "calls", "plan_s", "wall_s")


def row(rec: RunRecord) -> tuple[str, ...]:
    return (str(rec.world), "yes" if rec.solved else "NO", str(rec.executed), str(rec.sensing),
            str(rec.planner_calls), f"{rec.planning_seconds:.2f}", f"{rec.wall_seconds:.2f}")


def iter_table(records: list[RunRecord]) -> Iterator[str]:
    yield format_row(ROW_HEADER)
    for r in records:
        yield format_row(row(r))


def format_row(cells) -> str:
    widths = (5, 6, 7, 7, 5, 8, 8)
    return "  ".join(str(c).rjust(w) for c, w in zip(cells, widths))
