"""The ``bklva`` command line: a thin layer over the library API."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from importlib import resources
from pathlib import Path

from bklva import __version__
from bklva.agent.contingent import DEFAULT_ASSUMPTION_WEIGHT, TRANSLATIONS, AgentConfig, default_planner
from bklva.agent.robot import DEFAULT_MAX_STEPS
from bklva.app.backends import make_backend
from bklva.app.episode import run_task, summary_dict
from bklva.app.registry import DETECTORS, METHODS, PERCEIVERS, ModelOptions, Perception, build_detector, build_model, \
    build_perceiver
from bklva.app.rise import new_rise
from bklva.app.runner import EvalConfig, run_eval, task_sizes
from bklva.app.spot import run_spot
from bklva.belief.evidence import check_assumed_wrong, check_confidence
from bklva.belief.objects import parse_existence
from bklva.belief.state import Belief
from bklva.compile.ktranslate import k_translate
from bklva.compile.tagged import tagged_translate
from bklva.envs import rise
from bklva.envs.spot import load_site
from bklva.errors import BklvaError, ModelError
from bklva.limits import RANGES, check_value, option_name
from bklva.evaluation.contingent import ROW_HEADER, JsonRecorder, format_row, machine, row, run_contingent, runs_warning, summarize
from bklva.evaluation.metrics import OPTIMAL_TIME_LIMIT
from bklva.evaluation.records import check_episode_dir
from bklva.language.goal import GoalTranslationError, translate_goal
from bklva.outputs import folder_lock, inside, locked_folder, output_file, read_text, same_file, write_atomic
from bklva.pddl.ground import ground
from bklva.pddl.reader import load_task
from bklva.compile.writer import write_pddl
from bklva.perception.noise import NoiseSpec, check_alone
from bklva.perception.oracle import NoiseModel
from bklva.planners.fast_downward import FastDownwardConfig, search_options
from bklva.report import build_report
from bklva.tasks import TASKS, resolve_sizes, task_spec

EXIT_OK, EXIT_UNSOLVED, EXIT_ERROR = 0, 1, 2


def _bundled(name: str) -> Path:
    return Path(str(resources.files("bklva") / "data" / "problems" / name))


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="number of hidden worlds to run (default: all the problem has; 10 sampled when it has none)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed for sampled worlds and tag samples (default 0)")
    p.add_argument("--alias", default=None, metavar="A",
                   help="Fast Downward search alias, lama-first say (default: bklva's own choice by the task's "
                        "size: a lazy weighted A* with lama-first's heuristics up to 300 ground actions, "
                        "lama-first above)")
    p.add_argument("--planner-timeout", type=float, default=60.0, metavar="SEC",
                   help="wall-clock limit per planner call in seconds (default 60)")
    p.add_argument("--planner-memory", type=int, default=4096, metavar="MB", help="memory limit per planner call (default 4096)")
    p.add_argument("--planner-input", choices=("sas", "pddl"), default="sas",
                   help="hand Fast Downward a SAS+ file (search only, default) or PDDL (translator and search)")
    p.add_argument("--translation", choices=TRANSLATIONS, default="auto",
                   help="auto: K-translation, world-tagged when it finds no plan (default)")
    p.add_argument("--max-steps", type=int, default=500, metavar="N", help="executed-action limit per run (default 500)")
    p.add_argument("--max-worlds", type=int, default=100_000, metavar="N",
                   help="track the belief exactly up to N possible worlds, past that part by part where the "
                        "problem's clauses split it into parts of at most N, as known literals beyond (default 100000)")
    p.add_argument("--sensing-cost", type=float, default=1.0, metavar="C",
                   help="what a sensing action costs the planner, one real action costing 1 (default 1)")
    p.add_argument("--assumption-weight", type=float, default=DEFAULT_ASSUMPTION_WEIGHT, metavar="W",
                   help="actions a wrong guess of a sensing outcome is taken to cost per bit of surprise: "
                        "the planner prefers outcomes that hold in more possible worlds "
                        f"(default {DEFAULT_ASSUMPTION_WEIGHT:g}; 0 with --sensing-cost 1: every outcome alike)")
    p.add_argument("--json", metavar="FILE", help="write every run, with its executed actions, to FILE as it finishes")


def _add_belief_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--confidence", type=float, default=0.95, metavar="C",
                   help="probability an atom needs to count as known, in (0.5, 1) (default 0.95); "
                        "below it the agent looks again where the goal needs it")
    p.add_argument("--assume-wrong", type=float, default=None, metavar="Q",
                   help="error rate the belief assumes for each answer, in [0, 0.5) "
                        "(default: the oracle's true --noise-wrong; 0.1 for a model perceiver)")
    p.add_argument("--assume-sticky", type=float, default=None, metavar="S",
                   help="fraction of wrong answers the belief assumes repeat on the same image, in [0, 1] "
                        "(default: the oracle's true stickiness; 0 for a model perceiver)")
    p.add_argument("--existence", default=None, metavar="SPEC",
                   help="how detections weigh as evidence that an object exists, e.g. prior=0.8,miss=0.25,false=0.1 "
                        "(each optional; default: the detector's stated rates; see docs/detection.md)")


def _add_model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", metavar="NAME", help="model name on the OpenAI-compatible server (e.g. gpt-4o)")
    p.add_argument("--base-url", metavar="URL", help="server URL (default $OPENAI_BASE_URL, else OpenAI's)")
    p.add_argument("--samples", type=int, default=3, metavar="K", help="VLM samples per question, majority vote (default 3)")
    p.add_argument("--no-images", action="store_true", help="do not send images (text-only models)")
    p.add_argument("--model-timeout", type=float, default=60.0, metavar="SEC", help="seconds per model request (default 60)")
    p.add_argument("--cache-dir", metavar="DIR", help="model call cache (default $BKLVA_CACHE or ~/.cache/bklva/models)")


def _add_perception_options(p: argparse.ArgumentParser, vlm: str, oracle: str) -> None:
    """The options of how the agent perceives (``run`` and ``eval``); ``vlm`` / ``oracle`` name the choice of perceiver."""
    p.add_argument("--detector", choices=DETECTORS, default=None,
                   help="where objects come from: model (pointing in Molmo's format, the agent names what it finds; "
                        f"default with {vlm}) or oracle (the simulator's masks and names; default with "
                        f"{oracle}, an ablation with {vlm.split()[-1]})")
    p.add_argument("--pointer-url", metavar="URL", help="the pointing model's server (default: --base-url)")
    p.add_argument("--pointer-model", metavar="NAME", help="the pointing model's name (default: --model)")
    p.add_argument("--pointer-path", metavar="DIR", help="run Molmo in-process from this folder (the 'molmo' extra)")
    p.add_argument("--sam-path", metavar="DIR", help="mask each point with SAM from this folder (the 'sam' extra; "
                   "default: a depth window around the point)")
    p.add_argument("--scripted-pointing", metavar="SPEC", default=None,
                   help="point through bklva's scripted pointing server (a stand-in for Molmo that answers from the "
                        "rendered segmentation): jitter=PX,miss=P,false=N,seed=S, each optional ('' for exact)")
    p.add_argument("--noise", metavar="SPEC", default=None,
                   help="all the noise at once, e.g. jitter=10,miss=0.1,false=1,wrong=0.1,sticky=0.1 (keys: "
                        "jitter miss false wrong abstain sticky bias confident seed; see docs/evidence.md); "
                        "instead of --noise-wrong / --noise-abstain / --scripted-pointing")


def _model_options(args) -> ModelOptions:
    return ModelOptions(model=args.model, base_url=args.base_url, timeout=args.model_timeout, cache_dir=args.cache_dir)


def _perception(args) -> Perception:
    """How ``bklva run`` perceives, from its options."""
    return Perception(perceiver=args.perceiver, detector=args.detector, pointer_url=args.pointer_url,
                      pointer_model=args.pointer_model, pointer_path=args.pointer_path, sam_path=args.sam_path,
                      scripted_pointing=args.scripted_pointing, samples=args.samples,
                      send_images=not args.no_images, render=not args.no_render)


def _add_contingent_parser(sub) -> None:
    p = sub.add_parser("contingent", help="run the closed-loop agent on a contingent PDDL problem")
    p.add_argument("domain", metavar="DOMAIN", help="domain file")
    p.add_argument("problem", metavar="PROBLEM", help="problem file")
    p.add_argument("--hidden", metavar="FILE", help="file of (:hidden ...) true worlds, one run per form")
    _add_run_options(p)


def _add_demo_parser(sub) -> None:
    p = sub.add_parser("demo", help="run the closed-loop agent on the problem bklva bundles (fetch)")
    _add_run_options(p)


def _add_tasks_parser(sub) -> None:
    sub.add_parser("tasks", help="list the registered robot tasks and their sizes")


def _add_run_parser(sub) -> None:
    p = sub.add_parser("run", help="run the agent on a robot task, showing each step")
    p.add_argument("task", metavar="TASK", nargs="?", help="a task name (see 'bklva tasks'); optional with --rise")
    p.add_argument("--rise", metavar="DIR", help="run on a RISE dataset folder instead of a generated scene")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the hidden world and the noise (default 0)")
    p.add_argument("--size", action="append", default=[], metavar="KEY=VALUE", help="a task size, e.g. --size cups=4")
    p.add_argument("--noise-wrong", type=float, default=0.0, metavar="P", help="oracle's wrong-answer probability")
    p.add_argument("--noise-abstain", type=float, default=0.0, metavar="Q", help="oracle's abstention probability")
    p.add_argument("--max-steps", type=int, default=None, metavar="N", help="executed-action limit (default 200)")
    p.add_argument("--out", metavar="DIR", help="record the episode into DIR as it runs (one JSON line per step, images); "
                   "DIR must be empty or new")
    p.add_argument("--overwrite", action="store_true", help="let --out replace an earlier episode record in DIR")
    p.add_argument("--json", metavar="FILE", help="write the episode summary to FILE (replaced in one step)")
    p.add_argument("--no-render", action="store_true",
                   help="skip the images (what is in view still comes from the cameras' frusta and occlusion)")
    p.add_argument("--quiet", action="store_true", help="print only the final summary")
    p.add_argument("--perceiver", choices=PERCEIVERS, default="oracle",
                   help="oracle: what the views truly show (with --noise-*); vlm: a vision-language model")
    _add_perception_options(p, vlm="--perceiver vlm", oracle="--perceiver oracle")
    p.add_argument("--goal-text", metavar="TEXT", help="translate this goal with the model instead of the task's formal goal")
    p.add_argument("--robot", choices=("spot",), default=None,
                   help="run on a real robot instead of a simulated scene: spot (the 'spot' extra; see docs/spot.md); "
                        "credentials from $BKLVA_SPOT_USERNAME / $BKLVA_SPOT_PASSWORD or $BKLVA_SPOT_CREDENTIALS")
    p.add_argument("--hostname", metavar="HOST[:PORT]", help="the robot's address (with --robot)")
    p.add_argument("--site", metavar="FILE", help="the site's YAML file: named places, fixed objects, cameras, "
                   "time limits (with --robot)")
    p.add_argument("--dry-run", action="store_true",
                   help="with --robot: connect and look, log every command it would send, send no motion")
    p.add_argument("--allow-no-estop", action="store_true",
                   help="with --robot: move even though no E-Stop endpoint is registered with the robot")
    _add_belief_options(p)
    _add_model_options(p)


def _add_eval_parser(sub) -> None:
    p = sub.add_parser("eval", help="run every (task, method, seed, noise) episode; tables and plots")
    p.add_argument("--tasks", default="cup-pick-place,drawer-cleaning,empty-cup-removal,sort-weight", metavar="T1,T2",
                   help="comma-separated tasks (default: all four)")
    p.add_argument("--methods", default="bklva,random", metavar="M1,M2",
                   help=f"comma-separated: {', '.join(METHODS)} (default bklva,random)")
    p.add_argument("--seeds", type=int, default=10, metavar="N", help="seeds 0..N-1 (default 10)")
    p.add_argument("--noise-wrong", default="0", metavar="P,...", help="oracle wrong-answer rates (default 0)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="episodes at once: local processes, or the CPUs of the Ray started here (default 2); "
                        "with --ray-address, at most W at a time (default: every CPU of the cluster)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a process pool here (default); ray: Ray tasks (the 'ray' extra), see docs/distributed.md")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="a running Ray cluster (auto, HOST:6379, ray://HOST:10001); default: start a local Ray and stop it after")
    p.add_argument("--ray-shared-out", action="store_true",
                   help="--out is on a filesystem every Ray node mounts at the same path: workers write episode "
                        "records there instead of sending them back")
    p.add_argument("--attempts", type=int, default=3, metavar="N",
                   help="runs of an episode whose worker raised, was lost or timed out, before it is recorded as an "
                        "error (default 3; with local --workers 1 episodes run in this process, unguarded)")
    p.add_argument("--episode-timeout", type=float, default=3600.0, metavar="SEC",
                   help="seconds one episode may run before its worker is stopped and it runs again (default 3600)")
    p.add_argument("--model-rate", type=float, default=None, metavar="N",
                   help="at most N model requests a minute, all workers together (default: no limit)")
    p.add_argument("--out", default="eval", metavar="DIR", help="output folder (default ./eval); a rerun resumes it")
    p.add_argument("--max-steps", type=int, default=200, metavar="N")
    p.add_argument("--no-render", action="store_true", help="skip images (faster; the VLM methods need images)")
    p.add_argument("--size", action="append", default=[], metavar="KEY=VALUE",
                   help="a task size, e.g. --size drawers=8; it applies to every task of --tasks that has it")
    _add_perception_options(p, vlm="method bklva-vlm", oracle="method bklva")
    _add_belief_options(p)
    p.add_argument("--llm-model", metavar="NAME", help="the planning LLM of the two-model baselines (default: --model)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_model_options(p)


def _add_report_parser(sub) -> None:
    p = sub.add_parser("report", help="turn a recorded episode (or a bklva eval folder) into an HTML page")
    p.add_argument("folder", metavar="RUN_DIR", help="a folder from 'bklva run --out' or 'bklva eval --out'")
    p.add_argument("--out", metavar="FILE", help="the page to write (default RUN_DIR/report.html or RUN_DIR/index.html)")
    p.add_argument("--embed", action="store_true", help="embed the images in the page instead of linking them")


def _add_goal_parser(sub) -> None:
    p = sub.add_parser("goal", help="translate a goal stated in words into a domain-valid formula")
    p.add_argument("text", metavar="TEXT")
    p.add_argument("--task", required=True, metavar="TASK", help="the task whose domain and objects the goal is about")
    p.add_argument("--attempts", type=int, default=3, metavar="N", help="tries before giving up (default 3)")
    _add_model_options(p)


def _add_rise_parser(sub) -> None:
    p = sub.add_parser("rise", help="RISE datasets: write, check, fill, import and export them (docs/rise.md)")
    rsub = p.add_subparsers(dest="rise_command", metavar="ACTION")
    rsub.required = True
    q = rsub.add_parser("new", help="write a starter dataset for a task: states, objects, photo placeholders")
    q.add_argument("folder", metavar="DIR")
    q.add_argument("--task", required=True, metavar="TASK", help="the task the dataset is a variant of (see 'bklva tasks')")
    q.add_argument("--seed", type=int, default=0, metavar="S", help="which hidden world to start from (default 0)")
    q.add_argument("--size", action="append", default=[], metavar="KEY=VALUE")
    q.add_argument("--overwrite", action="store_true", help="replace an earlier dataset bklva wrote in DIR")
    q = rsub.add_parser("fill", help="add the failed transitions the domain's preconditions imply")
    q.add_argument("folder", metavar="DIR")
    q = rsub.add_parser("check", help="validate a RISE dataset folder and list every problem and warning")
    q.add_argument("folder", metavar="DIR")
    q = rsub.add_parser("import", help="convert a reference-implementation folder (transition_system.yaml and "
                                       "state_info/, or graph.json and images/) to RISE")
    q.add_argument("source", metavar="SRC")
    q.add_argument("folder", metavar="DIR")
    q.add_argument("--goal", metavar="PDDL", help="the goal formula (or --task to take a task's goal)")
    q.add_argument("--goal-text", metavar="TEXT", help="the goal in words")
    q.add_argument("--task", metavar="TASK", help="take the goal of this task (see 'bklva tasks')")
    q.add_argument("--type", action="append", default=[], metavar="NAME=TYPE",
                   help="the robot-domain type of an object, e.g. --type table=surface")
    q.add_argument("--initial", metavar="ID", help="the initial state (default: state 0, else the first)")
    q.add_argument("--overwrite", action="store_true", help="replace an earlier dataset bklva wrote in DIR")
    q = rsub.add_parser("export", help="write a generated task's state graph as a RISE dataset")
    q.add_argument("task", metavar="TASK")
    q.add_argument("folder", metavar="DIR")
    q.add_argument("--seed", type=int, default=0, metavar="S")
    q.add_argument("--size", action="append", default=[], metavar="KEY=VALUE")
    q.add_argument("--max-states", type=int, default=200, metavar="N", help="states explored breadth-first (default 200)")
    q.add_argument("--depth", action="store_true", help="also write depth and segmentation arrays (about 20x the size)")
    q.add_argument("--extra-views", type=int, default=1, metavar="N",
                   help="images per state from other viewpoints, shown by a look at a position (default 1; "
                        "0: the state's own body and hand views alone)")
    q.add_argument("--no-depth", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    q.add_argument("--overwrite", action="store_true", help="replace an earlier export in DIR")
    q = rsub.add_parser("schema", help="print the JSON Schema of rise.json")


def _add_compile_parser(sub) -> None:
    p = sub.add_parser("compile", help="write the K-translation of a problem's initial belief as classical PDDL")
    p.add_argument("domain", metavar="DOMAIN")
    p.add_argument("problem", metavar="PROBLEM")
    p.add_argument("--translation", choices=("k", "tagged"), default="k")
    p.add_argument("--out", metavar="DIR", default="compiled",
                   help="folder that receives domain.pddl and problem.pddl (default ./compiled, created if missing); "
                        "files of an earlier compile there are replaced, the input files never")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a domain.pddl or problem.pddl in --out that bklva did not write")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bklva", description="Belief-space planning: reach goals in worlds the agent cannot fully see."
    )
    parser.add_argument("--version", action="version", version=f"bklva {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_contingent_parser(sub)
    _add_demo_parser(sub)
    _add_tasks_parser(sub)
    _add_run_parser(sub)
    _add_eval_parser(sub)
    _add_report_parser(sub)
    _add_goal_parser(sub)
    _add_rise_parser(sub)
    _add_compile_parser(sub)
    return parser


def _print_err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# Options whose empty value means something ('' for exact pointing); every other option given
# as '' (or blanks) is refused: an empty --json, --out or --goal-text is a slip, never a request.
EMPTY_ALLOWED = frozenset({"scripted_pointing"})


def _command_actions(parser: argparse.ArgumentParser, args=None) -> list[argparse.Action]:
    """The options of the command ``args`` ran (every command's, without ``args``), subcommands followed."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            chosen = getattr(args, action.dest, None) if args is not None else None
            for name, sub in action.choices.items():
                if args is None or name == chosen:
                    out += _command_actions(sub, args)
        else:
            out.append(action)
    return out


def _shown(action: argparse.Action) -> str:
    return max(action.option_strings, key=len) if action.option_strings else (action.metavar or action.dest)


def numeric_options(parser: argparse.ArgumentParser) -> dict[str, str]:
    """Every option of every command whose argparse type is int or float: dest -> option string."""
    return {a.dest: _shown(a) for a in _command_actions(parser) if a.type in (int, float)}


def split_list(option: str, text: str, what: str) -> tuple[str, ...]:
    """``a,b`` -> ``('a', 'b')``; an empty list, an empty item or an item given twice is one clear error."""
    items = tuple(x.strip() for x in text.split(","))
    if not any(items):
        raise BklvaError(f"{option} names no {what}: give one or more, separated by commas")
    if "" in items:
        raise BklvaError(f"{option} has an empty item in {text!r}: give {what}s separated by single commas")
    seen = set()
    for x in items:
        if x in seen:
            raise BklvaError(f"{option} names {x!r} twice; each {what} runs once")
        seen.add(x)
    return items


def parse_rates(option: str, text: str) -> tuple[float, ...]:
    """``0,0.1`` -> ``(0.0, 0.1)``, each a probability, no rate twice (``0`` and ``0.0`` are one rate)."""
    items = split_list(option, text, "rate")
    try:
        rates = tuple(float(x) for x in items)
    except ValueError:
        raise BklvaError(f"{option} expects numbers separated by commas, got {text!r}") from None
    for v in rates:
        check_value("noise_wrong", v, option)
        if rates.count(v) > 1:
            raise BklvaError(f"{option} names the rate {v:g} twice ({', '.join(i for i, r in zip(items, rates) if r == v)}); "
                             "each rate runs once")
    return rates


def check_options(args, parser: argparse.ArgumentParser | None = None) -> None:
    """Every option of the command given, checked before any work: numbers against bklva.limits.RANGES
    (an int or float option without a range there is a bug, refused here), strings non-empty."""
    names = {a.dest: _shown(a) for a in _command_actions(parser or build_parser(), args)}
    for dest, value in vars(args).items():
        name = names.get(dest, option_name(dest))
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if dest not in RANGES:
                raise BklvaError(f"internal error: option {name} has no stated range in bklva.limits.RANGES")
            check_value(dest, value, name)
        elif isinstance(value, str) and not value.strip() and dest not in EMPTY_ALLOWED:
            raise BklvaError(f"{name} needs a value, got {value!r}")
        elif isinstance(value, list) and any(isinstance(v, str) and not v.strip() for v in value):
            raise BklvaError(f"{name} needs a value, got ''")


class _GroundingProgress:
    """Says on stderr how grounding goes, once it has taken a couple of seconds, every few seconds."""

    def __init__(self, quiet_for: float = 2.0, every: float = 5.0):
        self._clock = time.monotonic
        self._start = self._last = self._clock()
        self.quiet_for, self.every = quiet_for, every
        self.actions = 0
        self._timer = None

    def _translation(self, stage: str, kind: str) -> None:
        """A translation that takes more than ``quiet_for`` seconds is announced, and its end too."""
        if stage == "translate":
            what = "K-translation" if kind == "k" else "world-tagged translation"
            self._began = self._clock()
            self._timer = threading.Timer(self.quiet_for, _print_err, args=(
                f"bklva: translating: the {what} of {self.actions:,} ground actions for the planner ...",))
            self._timer.daemon = True
            self._timer.start()
        elif self._timer is not None:
            self._timer.cancel()
            took = self._clock() - self._began
            if took >= self.quiet_for:
                _print_err(f"bklva: translated in {took:.0f} s; planning")
            self._timer = None

    def __call__(self, schema: str | None, n) -> None:
        now = self._clock()
        if schema in ("translate", "translated"):
            self._translation(schema, n)
            return
        if schema is None:  # grounding is done
            self.actions = n
            if now - self._start >= self.quiet_for:
                _print_err(f"bklva: grounded {n:,} actions in {now - self._start:.0f} s")
            return
        if now - self._start >= self.quiet_for and now - self._last >= self.every:
            self._last = now
            _print_err(f"bklva: grounding: {n:,} ground actions so far ({now - self._start:.0f} s, action {schema!r})")


def _run(args, domain: str, problem: str, hidden: str | None) -> int:
    if args.json:
        output_file(args.json, "the runs (--json)")  # refused before any work, not after it
        for given in (domain, problem, hidden):
            if given is not None and same_file(args.json, given):
                raise BklvaError(f"--json would replace the input file {given}", path=args.json)
    if args.alias is not None:
        search_options(FastDownwardConfig(alias=args.alias))  # an unknown alias is bad input, not an unsolved world
    task, warnings = load_task(domain, problem, hidden)
    for w in warnings + [x for x in (runs_warning(task, args.runs),) if x]:
        _print_err(f"bklva: warning: {w}")
    limits = dict(time_limit=args.planner_timeout, memory_limit_mb=args.planner_memory, via=args.planner_input)
    planner = default_planner(**limits) if args.alias is None else FastDownwardConfig(alias=args.alias, **limits)
    agent = AgentConfig(translation=args.translation, max_steps=args.max_steps, seed=args.seed, max_worlds=args.max_worlds,
                        sensing_cost=args.sensing_cost, assumption_weight=args.assumption_weight)
    recorder = None
    if args.json:
        recorder = JsonRecorder(args.json, {
            "domain": str(domain), "problem": str(problem), "hidden": hidden,
            "config": {"alias": args.alias, "planner_timeout": args.planner_timeout, "planner_input": args.planner_input,
                       "translation": args.translation, "max_steps": args.max_steps, "seed": args.seed, "runs": args.runs,
                       "max_worlds": args.max_worlds, "sensing_cost": args.sensing_cost,
                       "assumption_weight": args.assumption_weight},
            "machine": machine(),
        })
    print(f"{task.problem.name}: {len(task.domain.actions)} action schemas, {len(task.objects)} objects", flush=True)
    print(format_row(ROW_HEADER), flush=True)
    failures = []

    def on_run(rec) -> None:
        print(format_row(row(rec)), flush=True)
        if not rec.solved:
            failures.append(rec)
        if recorder is not None:
            recorder.add(rec)

    records = run_contingent(task, runs=args.runs, seed=args.seed, planner=planner, agent=agent, on_run=on_run,
                             progress=_GroundingProgress())
    s = summarize(records)
    print(format_row(("all", f"{s['solved']}/{s['runs']}", f"{s['mean_executed']:.1f}", f"{s['mean_sensing']:.1f}",
                      f"{s['mean_planner_calls']:.1f}", f"{s['mean_planning_seconds']:.2f}", f"{s['mean_wall_seconds']:.2f}")))
    for rec in failures:
        why = rec.reason if rec.verified == "ok" else f"{rec.reason}; check: {rec.verified}"
        _print_err(f"bklva: world {rec.world} not solved: {why}")
    if args.json:
        print(f"runs written to {args.json}")
    return EXIT_OK if s["solved"] == s["runs"] else EXIT_UNSOLVED


# The first line of every file 'bklva compile' writes: a file without it is the user's own,
# never replaced without --overwrite.
COMPILED_MARK = "; written by bklva compile (a later 'bklva compile --out' into this folder replaces it)\n"


def _compile_targets(args) -> tuple[Path, Path]:
    """Where compile writes, checked before any work: inside --out (no link followed), never onto an
    input file, a folder or a device, never over a file bklva did not write (unless --overwrite)."""
    out = Path(args.out)
    targets = (inside(out, "domain.pddl", "the translation"), inside(out, "problem.pddl", "the translation"))
    for t in targets:
        for given in (args.domain, args.problem):
            if same_file(t, given):
                raise BklvaError(f"writing the translation here would replace the input file {given}; "
                                 "choose another --out folder", path=str(t))
        if out.is_dir():
            output_file(t, "the translation", follow_symlinks=False)
        if t.is_file() and not args.overwrite and not _written_by_compile(t):
            raise BklvaError("the folder already holds this file and bklva did not write it; choose another --out "
                             "folder, or --overwrite to replace it", path=str(t))
    return targets


def _written_by_compile(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.readline() == COMPILED_MARK
    except OSError:
        return False


def _compile(args) -> int:
    targets = _compile_targets(args)
    task, warnings = load_task(args.domain, args.problem)
    for w in warnings:
        _print_err(f"bklva: warning: {w}")
    gtask = ground(task, progress=_GroundingProgress())
    belief = Belief.initial(gtask)
    if args.translation == "k":
        ctask = k_translate(gtask, belief.known_true, belief.known_false)
    else:
        ctask = tagged_translate(gtask, belief.worlds)
    dom, prob = write_pddl(ctask)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BklvaError(f"cannot create the output folder: {exc.strerror}", path=str(out)) from None
    with folder_lock(out, "the output folder"):
        for t, text in zip(_compile_targets(args), (dom, prob)):  # checked again: the folder may have changed
            write_atomic(t, COMPILED_MARK + text, "the translation", follow_symlinks=False)
    print(f"{len(ctask.fluents)} fluents, {len(ctask.actions)} actions, {len(ctask.axioms)} axioms -> "
          f"{targets[0]}, {targets[1]}")
    return EXIT_OK


def _tasks(args) -> int:
    for spec in TASKS.values():
        sizes = ", ".join(f"{k}={v} ({lo}-{hi})" for (k, v), (lo, hi) in zip(spec.params.items(), spec.limits.values()))
        ref = f"; the paper's reference optimum at these sizes: {spec.reference_optimum}" if spec.reference_optimum else ""
        print(f"{spec.name}\n  {spec.description}\n  sizes: {sizes}{ref}\n  goal: {spec.goal_text}\n  formula: {spec.goal_pddl}")
    return EXIT_OK


def _parse_sizes(items: list[str]) -> dict[str, int]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise BklvaError(f"--size expects KEY=VALUE, got {item!r}")
        if key.strip() in out:
            raise BklvaError(f"--size {key.strip()} is given twice; give each size once")
        try:
            out[key.strip()] = int(value)
        except ValueError:
            raise BklvaError(f"--size {key}: {value!r} is not an integer") from None
    return out


class _Console:
    """Prints each step of an episode as it happens (with ``quiet``, nothing of the steps).

    When the episode ends, the shortest plan is searched for SPL; a search that takes more
    than a couple of seconds is announced on stderr rather than left to look like a hang.
    """

    def __init__(self, quiet: bool = False, notice_after: float = 2.0):
        self.quiet = quiet
        self.notice_after = notice_after
        self._timer = None

    def start(self, initial, obs, belief) -> None:
        if self.quiet:
            return
        print(f"step 0: sees {', '.join(initial['visible']) or 'nothing'}", flush=True)

    def step(self, rec, obs, belief) -> None:
        if self.quiet:
            return
        line = f"step {rec.step}: {rec.action}"
        if not rec.legal:
            print(line + "  ILLEGAL", flush=True)
            return
        if rec.sensed:
            value = "unknown" if rec.sensed_value is None else str(rec.sensed_value).lower()
            line += f"  -> {rec.sensed} is {value}"
        print(line, flush=True)
        if rec.new_objects:
            print(f"    discovered: {', '.join(rec.new_objects)}")
        # Newly known-true and newly unknown atoms in full; newly known-false ones are many
        # (every relation a new object is not in), so only their number, unless few.
        changes = [f"+{a}" for a in rec.gained_true] + [f"?{a}" for a in rec.lost]
        if len(rec.gained_false) <= 3:
            changes += [f"-{a}" for a in rec.gained_false]
        else:
            changes.append(f"(and {len(rec.gained_false)} atoms now known false)")
        if changes:
            print(f"    belief: {' '.join(changes)}")
        for c in rec.contradictions:
            print(f"    contradiction: {c}")
        if rec.replan:
            print(f"    replan: {rec.replan}", flush=True)

    def end(self, episode) -> None:
        self._timer = threading.Timer(self.notice_after, _print_err, args=(
            f"bklva: computing the shortest plan for SPL (at most {OPTIMAL_TIME_LIMIT:g} s; "
            "without it SPL is n/a) ...",))
        self._timer.daemon = True
        self._timer.start()

    def done(self) -> None:
        if self._timer is not None:
            self._timer.cancel()


def _eval(args) -> int:
    noise = parse_rates("--noise-wrong", args.noise_wrong)
    if args.existence is not None:
        parse_existence(args.existence)
    tasks, methods = split_list("--tasks", args.tasks, "task"), split_list("--methods", args.methods, "method")
    if args.noise is not None:  # the one noise specification; --noise-wrong may sweep the rate it does not name
        spec, sweep = NoiseSpec.parse(args.noise), args.noise_wrong.strip() not in ("", "0")
        check_alone(spec, sweep and "wrong" in spec.given, 0, args.scripted_pointing)
        noise = noise if sweep else (spec.wrong,)
    if args.backend == "local" and (args.ray_shared_out or args.ray_address is not None):
        raise BklvaError(f"{'--ray-address' if args.ray_address is not None else '--ray-shared-out'} needs --backend ray")
    cfg = EvalConfig(tasks=tasks, methods=methods, seeds=args.seeds, noise_wrong=noise,
                     workers=2 if args.workers is None else args.workers, out=args.out, max_steps=args.max_steps, render=not args.no_render,
                     model=args.model, llm_model=args.llm_model, base_url=args.base_url, samples=args.samples,
                     cache_dir=args.cache_dir, model_timeout=args.model_timeout, send_images=not args.no_images,
                     sizes=task_sizes(tasks, _parse_sizes(args.size)) if args.size else {},
                     confidence=args.confidence, assume_wrong=args.assume_wrong, model_rate=args.model_rate,
                     detector=args.detector, pointer_url=args.pointer_url, pointer_model=args.pointer_model,
                     pointer_path=args.pointer_path, sam_path=args.sam_path, scripted_pointing=args.scripted_pointing,
                     noise=args.noise, existence=args.existence, assume_sticky=args.assume_sticky)
    backend = make_backend(args.backend, workers=args.workers if args.backend == "ray" else cfg.workers,
                           address=args.ray_address, attempts=args.attempts, timeout=args.episode_timeout,
                           shared_out=args.ray_shared_out)
    rows = run_eval(cfg, progress=not args.no_progress, backend=backend)
    print(read_text(Path(args.out) / "summary.md", "summary.md"))
    print(f"{len(rows)} episodes in {args.out}: results.jsonl, results.csv, results.json, summary.md, plots/")
    return EXIT_OK


def _goal(args) -> int:
    task_spec(args.task)
    model = build_model(_model_options(args))
    try:
        t = translate_goal(args.text, args.task, model, max_attempts=args.attempts)
    except GoalTranslationError as exc:
        _print_err(f"bklva: no valid goal: {exc.message}")
        return EXIT_UNSOLVED
    print(t.pddl)
    if t.errors:
        _print_err(f"bklva: valid after {t.attempts} attempts; rejected: " + "; ".join(t.errors))
    return EXIT_OK


def _rise(args) -> int:
    if args.rise_command in ("new", "import", "export", "fill"):
        # One writer per dataset folder: a second 'bklva rise ...' writing into it is refused.
        with locked_folder(args.folder, "the dataset folder"):
            return _rise_command(args)
    return _rise_command(args)


def _rise_command(args) -> int:
    if args.rise_command == "schema":
        print(rise.schema_path().read_text(encoding="utf-8"), end="")
        return EXIT_OK
    if args.rise_command == "check":
        result = rise.check_rise(args.folder)
        for msg in result.problems:
            _print_err(msg)
        for msg in result.warnings:
            _print_err(f"warning: {msg}")
        if result.problems:
            _print_err(f"bklva: {len(result.problems)} problem(s) in {args.folder}")
            return EXIT_ERROR
        ds = result.dataset
        optimum = rise.rise_optimum(ds)
        print(f"{args.folder}: a valid RISE dataset: task {ds.task}, {len(ds.objects)} objects, {len(ds.states)} states, "
              f"{sum(len(s.transitions) for s in ds.states.values())} transitions; the goal is reached (and known) "
              f"in {optimum} steps at best" + (f"; {len(result.warnings)} warning(s)" if result.warnings else ""))
        return EXIT_OK
    if args.rise_command == "fill":
        print(f"{args.folder}: {rise.fill_rise(args.folder).summary()}")
        return EXIT_OK
    if args.rise_command == "new":
        path = new_rise(args.folder, args.task, seed=args.seed, sizes=_parse_sizes(args.size),
                             overwrite=args.overwrite)
        ds = rise.load_rise(args.folder, files=False, graph=False)
        print(f"wrote {path}: {len(ds.states)} states of {args.task} with placeholder photos (states/*/photo.png); "
              f"replace them with photographs, then run 'bklva rise fill {args.folder}' and 'bklva rise check {args.folder}'")
        return EXIT_OK
    if args.rise_command == "import":
        types = {}
        for item in args.type:
            name, sep, typ = item.partition("=")
            if not sep or not name.strip() or not typ.strip():
                raise BklvaError(f"--type expects NAME=TYPE, got {item!r}")
            if name.strip() in types:
                raise BklvaError(f"--type {name.strip()} is given twice; give each object's type once")
            types[name.strip()] = typ.strip()
        r = rise.import_reference(args.source, args.folder, goal_pddl=args.goal, task=args.task,
                                  goal_text=args.goal_text, types=types, initial=args.initial,
                                  overwrite=args.overwrite)
        dropped = f"; left out (belief or derived): {', '.join(r.dropped_predicates)}" if r.dropped_predicates else ""
        print(f"wrote {r.path}: {r.states} states, {r.transitions} transitions{dropped}")
        for note in r.notes:
            print(f"  note: {note}")
        if r.reference_optimal is not None:
            print(f"  the dataset's optimal_path: {r.reference_optimal} steps; bklva's optimum: "
                  f"{rise.rise_optimum(rise.load_rise(args.folder))}")
        return EXIT_OK

    sizes = _parse_sizes(args.size)
    if args.max_states < 1:
        raise BklvaError("--max-states must be at least 1")
    # The agent's own run is always part of the export, so the same agent can replay it.
    r = run_task(args.task, seed=args.seed, sizes=sizes, compute_optimal=False, render=False)
    path = rise.export_rise(args.task, args.folder, seed=args.seed, sizes=sizes, max_states=args.max_states,
                            trajectories=[[s.action for s in r.episode.steps]], depth=args.depth,
                            extra_views=args.extra_views,
                            overwrite=args.overwrite, log=lambda msg: _print_err(f"bklva: {msg}"))
    print(f"wrote {path}")
    return EXIT_OK


def _report(args) -> int:
    notes: list[str] = []
    page = build_report(args.folder, args.out, embed=args.embed, notes=notes)
    for note in notes:
        _print_err(f"bklva: warning: {note}")
    print(f"wrote {page}")
    return EXIT_OK


def _print_accounting(model) -> None:
    a = model.accounting
    failed = f", {a.failures} failed" if a.failures else ""
    retries = f", {a.retries} retries" if a.retries else ""
    print(f"model calls {a.calls} answered{failed}{retries}, cache hits {a.cache_hits}, "
          f"tokens in {a.input_tokens} out {a.output_tokens}, latency {a.latency:.1f} s")


def _robot_options(args):
    """The robot options checked before any work: the site (or None), or one clear error."""
    if args.robot is None:
        given = [o for o, v in (("--hostname", args.hostname), ("--site", args.site), ("--dry-run", args.dry_run),
                                ("--allow-no-estop", args.allow_no_estop)) if v]
        if given:
            raise BklvaError(f"{', '.join(given)} go(es) with --robot spot")
        return None
    if not args.hostname:
        raise BklvaError("--robot spot needs the robot's address: --hostname HOST[:PORT]")
    if args.rise is not None or args.task is None:
        raise BklvaError("--robot runs a task on the robot: name the task (see 'bklva tasks'), without --rise")
    if args.size:
        raise BklvaError("--size does not apply with --robot: the robot's site has the objects it has")
    if args.perceiver != "vlm" or args.detector == "oracle":
        raise BklvaError("a robot has no ground truth and no simulator's masks: use --perceiver vlm with a pointing "
                         "model (--pointer-url / --pointer-path), not the oracle")
    if args.scripted_pointing is not None:
        raise BklvaError("--scripted-pointing answers from a simulator's segmentation, which a robot has not: "
                         "point with a model (--pointer-url URL or --pointer-path DIR)")
    if args.no_render or args.noise_wrong or args.noise_abstain:
        raise BklvaError("--no-render and --noise-* are for simulated scenes, not for --robot")

    return load_site(args.site)


def _run_scene(args):
    """``(site, sizes, dataset, title, goal shown)`` of ``bklva run``, checked before anything is printed."""
    if args.task is None and args.rise is None:
        raise BklvaError("name a task (see 'bklva tasks') or give --rise DIR")
    site = _robot_options(args)
    sizes = _parse_sizes(args.size)
    dataset = None
    if args.rise is not None:
        dataset = rise.load_rise(args.rise)
        if args.task is not None and args.task != dataset.task:
            raise BklvaError(f"--rise {args.rise} holds a dataset of task {dataset.task!r}, not {args.task!r}; "
                             f"leave TASK out to run the dataset's own task")
        if sizes:
            raise BklvaError("--size does not apply with --rise: a dataset has the objects it was photographed with")
        title, goal_shown = f"{dataset.task} (RISE {args.rise})", dataset.goal_text or dataset.goal_pddl
    else:
        spec = task_spec(args.task)
        resolve_sizes(spec, sizes)  # a bad --size is an error before anything is printed
        title, goal_shown = f"{spec.name} (seed {args.seed})", spec.goal_text
        if args.robot is not None:
            title = f"{spec.name} on {args.robot} {args.hostname}" + (" (dry run)" if args.dry_run else "")
    return site, sizes, dataset, title, goal_shown


def _check_run_outputs(args) -> None:
    """Where the episode goes is checked before any work (and before any model call)."""
    if args.json:
        if args.out and os.path.realpath(args.json) == os.path.realpath(os.path.join(args.out, "episode.jsonl")):
            raise BklvaError("--json would replace the episode record that --out writes; name another file",
                             path=args.json)
        output_file(args.json, "the episode summary (--json)")
    if args.out:
        check_episode_dir(args.out, overwrite=args.overwrite)


def _run_perceiver(args):
    """``(model or None, perceiver or None for the oracle's default, scripted pointing server or None)``."""
    models = _model_options(args)
    model = build_model(models) if args.perceiver == "vlm" or args.goal_text else None
    perception = _perception(args)
    detector, pointing_server = build_detector(perception, models, model)
    return model, build_perceiver(perception, model, detector, _noise_model(args)), pointing_server


def _take_noise(args) -> None:
    """``--noise``: the one noise specification (``bklva.perception.noise``), parsed once, in the other options' places."""
    if args.noise is not None:
        spec = args.noise_spec = NoiseSpec.parse(args.noise)
        check_alone(spec, args.noise_wrong, args.noise_abstain, args.scripted_pointing)
        args.noise_wrong, args.noise_abstain, args.scripted_pointing = spec.wrong, spec.abstain, spec.pointing_text(args.seed)


def _noise_model(args) -> NoiseModel:
    spec = getattr(args, "noise_spec", None)
    return spec.oracle(args.seed) if spec is not None else NoiseModel(args.noise_wrong, args.noise_abstain, args.seed)


def _run_goal(args, dataset, model):
    """The goal formula ``--goal-text`` translates to (None: the task's or the dataset's own)."""
    if not args.goal_text:
        return None
    try:
        if dataset is not None:
            t = rise.translate_dataset_goal(args.goal_text, dataset, model)
        else:
            t = translate_goal(args.goal_text, args.task, model)
    except GoalTranslationError as exc:
        raise BklvaError(f"no valid goal from --goal-text: {exc.message}") from None
    if not args.quiet:
        print(f"goal from text: {t.pddl}", flush=True)
    return t.formula


def _run_episode(args, site, sizes, dataset, perceiver, goal, pointing_server, console):
    """The episode of ``bklva run``: on the robot (``--robot``) or on a simulated scene or dataset."""
    common = dict(max_steps=args.max_steps or DEFAULT_MAX_STEPS, out_dir=args.out, observer=console, goal=goal,
                  goal_text=args.goal_text, overwrite=args.overwrite, confidence=args.confidence,
                  assume_wrong=args.assume_wrong)
    if args.robot is not None:
        return run_spot(args.task, args.hostname, perceiver=perceiver, site=site, dry_run=args.dry_run,
                        allow_no_estop=args.allow_no_estop, **common)
    return run_task(args.task, seed=args.seed, sizes=sizes, noise=_noise_model(args),
                    existence=None if args.existence is None else parse_existence(args.existence),
                    assume_sticky=args.assume_sticky,
                    render=not args.no_render, rise=dataset, perceiver=perceiver, pointing_server=pointing_server,
                    **common)


def _print_run_result(args, r, model) -> None:
    opt = "?" if r.optimal is None else str(r.optimal)
    score = "n/a" if r.spl is None else f"{r.spl:.2f}"
    print(f"{'success' if r.success else 'FAILURE'}: {r.reason}; steps {r.executed}, optimal {opt}, SPL {score}, "
          f"planner calls {r.planner_calls} ({r.planning_seconds:.2f} s), wall {r.wall_seconds:.2f} s")
    if r.episode.looks_again:
        print(f"looked again {r.episode.looks_again} time(s) where the evidence was not yet enough")
    if r.wrong_beliefs:
        print(("a lucky success: " if r.success else "") + "the final belief was wrong about "
              + "; ".join(r.wrong_beliefs))
    if model is not None:
        _print_accounting(model)
    if args.out:
        print(f"episode recorded in {args.out}")
    if args.json:
        write_atomic(args.json, json.dumps(summary_dict(r), indent=1) + "\n", "the episode summary (--json)")
        print(f"summary written to {args.json}")


def _run_task(args) -> int:
    _take_noise(args)
    check_confidence(args.confidence)  # before anything is printed
    if args.assume_wrong is not None:
        check_assumed_wrong(args.assume_wrong)
    if args.existence is not None:
        parse_existence(args.existence)
    site, sizes, dataset, title, goal_shown = _run_scene(args)
    _check_run_outputs(args)
    model, perceiver, pointing_server = _run_perceiver(args)
    goal = _run_goal(args, dataset, model)
    if not args.quiet:
        print(f"{title}: {args.goal_text or goal_shown}", flush=True)
    console = _Console(quiet=args.quiet)
    try:
        r = _run_episode(args, site, sizes, dataset, perceiver, goal, pointing_server, console)
    except ModelError as exc:
        if model is None:
            raise
        # The model server failed mid-episode: the episode is stuck, and the counts say how.
        print(f"FAILURE: stuck: model error: {exc.message}")
        _print_accounting(model)
        return EXIT_UNSOLVED
    finally:
        console.done()
        if pointing_server is not None:
            pointing_server.close()
    _print_run_result(args, r, model)
    return EXIT_OK if r.success else EXIT_UNSOLVED


def _dispatch(args) -> int:
    if args.command == "contingent":
        return _run(args, args.domain, args.problem, args.hidden)
    if args.command == "demo":
        d = _bundled("fetch")
        return _run(args, str(d / "domain.pddl"), str(d / "problem.pddl"), None)
    commands = {"compile": _compile, "tasks": _tasks, "run": _run_task, "rise": _rise, "goal": _goal, "eval": _eval,
                "report": _report}
    return commands[args.command](args)


class _Stdout:
    """Standard output as bklva writes it, remembering a write that failed (``> /dev/full``, a full disk)."""

    def __init__(self, stream):
        self.stream = stream
        self.failed: OSError | None = None

    def write(self, text: str) -> int:
        try:
            return self.stream.write(text)
        except OSError as exc:
            self.failed = exc
            raise

    def flush(self) -> None:
        try:
            self.stream.flush()
        except OSError as exc:
            self.failed = exc
            raise

    def __getattr__(self, name):
        return getattr(self.stream, name)


def _discard_stdout() -> None:
    """What is still buffered for a standard output that failed goes nowhere, so that Python's own
    flush at exit has nothing left to fail on (and prints no 'Exception ignored')."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass  # not a real file (a test's capture): nothing flushes it at exit


class _Terminated(Exception):
    """SIGTERM, raised in the main thread so that every ``finally`` runs (temporary folders,
    servers, the planner's process group) before the command exits with 143."""


def _on_sigterm(signum, frame):  # noqa: ARG001
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    out = sys.stdout = _Stdout(sys.stdout)
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main else None
    try:
        check_options(args, parser)
        code = _dispatch(args)
        sys.stdout.flush()  # a write error of the last lines is an error of this command, not of the exit
        return code
    except BklvaError as exc:
        _print_err(f"bklva: error: {exc}")
        return EXIT_ERROR
    except KeyboardInterrupt:
        _print_err("bklva: interrupted")
        return 130
    except _Terminated:
        _print_err("bklva: terminated")
        return 143
    except BrokenPipeError:
        # The reader of our output went away (e.g. `| head`); nothing left to say.
        sys.stderr.close()
        return EXIT_OK
    except OSError as exc:
        if out.failed is not None:
            _print_err(f"bklva: error: cannot write to standard output: {exc.strerror or exc}")
        else:  # a file error bklva did not turn into its own message: still one line, never a traceback
            where = f"{exc.filename}: " if exc.filename else ""
            _print_err(f"bklva: error: {where}{exc.strerror or exc}")
        return EXIT_ERROR
    finally:
        sys.stdout = out.stream
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if out.failed is not None:
            _discard_stdout()


if __name__ == "__main__":
    sys.exit(main())
