"""One episode of a robot task, end to end: world, environment, perceiver, agent, metrics."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from bklva.agent.robot import (
    DEFAULT_MAX_STEPS,
    RobotAgent,
    RobotAgentConfig,
    RobotEpisode,
)
from bklva.belief.association import goal_constants
from bklva.belief.evidence import DEFAULT_CONFIDENCE
from bklva.envs.rise import RiseDataset, RiseEnv, load_rise, rise_optimum
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.errors import BklvaError
from bklva.evaluation.metrics import optimal_length, spl
from bklva.evaluation.records import EpisodeWriter, Tee
from bklva.envs.pointing_server import FeedingEnv
from bklva.perception.oracle import NoiseModel, OraclePerceiver
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig
from bklva.tasks import make_world, resolve_sizes, task_goal, task_spec


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    seed: int
    sizes: dict
    success: bool
    reason: str
    executed: int
    optimal: int | None
    spl: float | None  # None: a success whose optimum is unknown (a RISE dataset without one)
    planner_calls: int
    planning_seconds: float
    wall_seconds: float
    replans: tuple[str, ...]
    episode: RobotEpisode
    # Whether the final belief agreed with the world on every atom of the goal it held a value
    # for (None where the world cannot be read); a success with a wrong belief is luck.
    belief_agrees: bool | None = None
    wrong_beliefs: tuple[str, ...] = ()
    # With a model detector: association precision and recall of object identities (envs.names).
    identities: dict | None = None

    @property
    def lucky(self) -> bool:
        return self.success and self.belief_agrees is False


def run_task(
    task: str,
    *,
    seed: int = 0,
    sizes: dict[str, int] | None = None,
    noise: NoiseModel | None = None,
    max_steps: int = DEFAULT_MAX_STEPS,
    render: bool = True,
    out_dir=None,
    observer=None,
    planner: FastDownwardConfig | None = None,
    compute_optimal: bool = True,
    perceiver=None,
    rise=None,
    goal=None,
    goal_text: str | None = None,
    overwrite: bool = False,
    confidence: float = DEFAULT_CONFIDENCE,
    assume_wrong: float | None = None,
    pointing_server=None,
    existence=None,
    assume_sticky: float | None = None,
    environment=None,
) -> EpisodeResult:
    """Run the bklva agent on ``task``; ``out_dir`` records the episode as it runs.

    With ``rise`` (a RISE dataset folder, or a loaded ``RiseDataset``) the agent runs on
    the dataset instead of a generated scene: the task's name, goal (text and formula),
    sizes and objects are the dataset's (``task`` may be left empty; naming another task
    is an error), and the optimum is a shortest path in the dataset's own graph.
    ``out_dir`` must be empty or new; ``overwrite=True`` replaces an earlier episode there.
    ``pointing_server`` (a ``ScriptedPointingServer``) is shown every frame the environment
    renders, so that a perceiver pointing through it finds the objects in them.
    ``environment``: an environment to run on instead of a generated scene (a robot:
    ``bklva.envs.spot``); the task gives the goal and the objects it names, the record names
    the environment by its ``describe``, and there is no optimum (SPL is unknown).
    """
    env = environment
    given_goal = goal
    ds = None
    if rise is not None:
        ds = rise if isinstance(rise, RiseDataset) else load_rise(rise)
        if task and task != ds.task:
            raise BklvaError(f"the RISE dataset in {ds.folder} is of task {ds.task!r}, not {task!r}; "
                             f"leave the task out to run the dataset's own", path=str(ds.index))
        env = RiseEnv(ds, agent_names=bool(getattr(perceiver, "own_names", False)))
        task = ds.task
        goal = given_goal or ds.goal()
        params = dict(ds.sizes)
        shown_text, shown_pddl = ds.goal_text, ds.goal_pddl
    else:
        spec = task_spec(task)
        params = resolve_sizes(spec, sizes)
        shown_text, shown_pddl = spec.goal_text, spec.goal_pddl
    goal = goal if goal is not None else task_goal(task)
    noise = noise or NoiseModel(seed=seed)
    perceiver = perceiver or OraclePerceiver(noise)
    writer = None
    if out_dir is not None:
        writer = EpisodeWriter(out_dir, {
            "task": task, "seed": seed, "sizes": params, "goal_text": shown_text, "goal": shown_pddl,
            "perceiver": type(perceiver).__name__, "noise": noise.as_dict(),
            "confidence": confidence, "assume_wrong": assume_wrong,
            **({"existence": asdict(existence)} if existence is not None else {}),
            **({"assume_sticky": assume_sticky} if assume_sticky is not None else {}),
            "max_steps": max_steps, "environment": f"rise:{ds.folder}" if ds is not None else
            getattr(environment, "describe", "generated") if environment is not None else "generated",
            "goal_translated_from": goal_text, "goal_formula": None if given_goal is None else str(given_goal),
            **({"objects": [{"name": o.name, "type": o.type, "description": o.description} for o in ds.objects]}
               if ds is not None else {}),
        }, images=render, overwrite=overwrite)
    env = _environment(env, task, params, render, pointing_server, perceiver)
    agent = RobotAgent(goal, perceiver, FastDownward(planner),
                       RobotAgentConfig(max_steps=max_steps, confidence=confidence, assume_wrong=assume_wrong,
                                        existence=existence, assume_sticky=assume_sticky))
    if getattr(perceiver, "own_names", False):
        # The objects the goal names (box1, bin1) are the user's words, not the simulator's masks:
        # the agent gives these names to the first objects of their types it finds.
        agent.named_objects = goal_constants(goal, dict(ds.types) if ds is not None else dict(spec.named))
    wrong: tuple[str, ...] | None = None
    try:
        episode = agent.run(env, seed=seed, recorder=Tee(writer, observer))
        wrong = _wrong_beliefs(agent, episode, env)
        identities = env.identities() if getattr(perceiver, "own_names", False) and hasattr(env, "identities") else None
        # The agent's word is not enough: the task's own goal must hold in the hidden world
        # (a noisy perceiver, or a goal translated wrongly, can make the agent stop early).
        try:
            in_world = env.goal_reached()
        except BklvaError:
            in_world = True  # a dataset that states no goal of its own cannot be checked
    finally:
        env.close()
    success, reason = episode.success, episode.reason
    if success and not in_world:
        success, reason = False, "the agent believes the goal holds, but the task's goal does not hold in the world"
    if not compute_optimal or environment is not None:
        optimal = None
    elif ds is not None:
        optimal = rise_optimum(ds)  # a shortest path in the dataset's graph to its goal, known
    else:
        optimal = optimal_length(make_world(task, seed, params))
    score = spl(success, optimal, episode.executed)
    if (ds is not None or environment is not None) and success and optimal is None:
        score = None  # no optimum to measure against: SPL is unknown, not 0
    result = EpisodeResult(task, seed, params, success, reason, episode.executed, optimal, score, episode.planner_calls,
                           round(episode.planning_seconds, 4), round(episode.wall_seconds, 4), episode.replans[1:], episode,
                           None if wrong is None else not wrong, wrong or (), identities)
    if writer is not None:
        doc = summary_dict(result)
        accounting = getattr(perceiver, "accounting", None)
        if accounting is not None:
            doc["model_calls"] = accounting.as_dict()
        if getattr(perceiver, "log", None):
            doc["model_log"] = perceiver.log[-200:]
        writer.summary(doc)
    return result


def _environment(env, task: str, params: dict, render: bool, pointing_server, perceiver):
    """The environment an episode runs on, with the perceiver connected to it.

    ``env`` is a given environment (a RISE dataset's, a robot) or None for a generated scene
    of ``task`` at ``params``. This is the one place where an episode's environment and its
    perceiver meet: whatever the perceiver needs of the environment is handed over here.
    """
    if env is None:
        env = RobotEnv(task, params, EnvConfig(render=render, agent_names=bool(getattr(perceiver, "own_names", False))))
    if pointing_server is not None:
        env = FeedingEnv(env, pointing_server)
    if getattr(perceiver, "needs_oracle", False):
        channel = getattr(env, "oracle_channel", None)
        if channel is None:
            raise BklvaError(f"the {type(perceiver).__name__} reads the simulator's truth, which this environment "
                             f"has not (a robot): use a model perceiver and detector")
        perceiver.connect(channel())  # the oracle channel, handed to the perceiver that reads it and to no one else
    return env


def summary_dict(r: EpisodeResult) -> dict:
    return {"task": r.task, "seed": r.seed, "sizes": r.sizes, "success": r.success, "reason": r.reason,
            "executed": r.executed, "optimal": r.optimal,
            "spl": None if r.spl is None else round(r.spl, 4), "planner_calls": r.planner_calls,
            "planning_seconds": r.planning_seconds, "wall_seconds": r.wall_seconds, "replans": list(r.replans),
            "belief_agrees": r.belief_agrees, "lucky": r.lucky, "wrong_beliefs": list(r.wrong_beliefs),
            "looks_again": r.episode.looks_again,
            **({"identities": r.identities} if r.identities is not None else {})}


def _wrong_beliefs(agent: RobotAgent, episode: RobotEpisode, env) -> tuple[str, ...] | None:
    """The goal's atoms the final belief holds with the wrong value (evaluation only: reads the world)."""
    belief = episode.belief
    try:
        world = env.hidden_state
    except (BklvaError, AttributeError):
        return None
    if belief is None:
        return None
    known = belief.at(agent.confidence)
    # The agent's names (its own, with a model detector) become the world's through the
    # environment's resolution by position; a phantom's atoms are false in the world.
    resolve = getattr(env, "resolve_name", None)
    out = []
    for atom in sorted(agent.goal_atoms(belief)):
        value = known.value(atom)
        if value is None:
            continue
        seen = atom
        if resolve is not None:
            args = tuple(resolve(a) for a in atom.args)
            seen = None if None in args else type(atom)(atom.pred, args)
        true = seen is not None and seen in world
        if value != true:
            out.append(f"{atom}: believed {str(value).lower()}, {str(true).lower()} in the world")
    # An object the final belief holds as existing that names no body is a phantom believed in: a
    # success with one is luck too (objects not yet known to exist are not believed in).
    if resolve is not None:
        tentative = getattr(belief, "tentative", frozenset())
        for o in belief.objects:
            if o.name not in tentative and o.position is not None and resolve(o.name) is None:
                out.append(f"{o.name}: believed to exist, names nothing in the world (a phantom)")
    return tuple(out)
