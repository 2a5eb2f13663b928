"""``bklva eval``: every (task, method, seed, noise) episode, in parallel, resumable.

Each finished episode is appended to ``OUT/results.jsonl`` the moment it ends (and
its step-by-step record lies in ``OUT/episodes/<key>/``), so a rerun skips what is done
and a killed run loses nothing. At the end come ``results.json``, ``results.csv``,
``summary.md`` (the paper's table: success rate and SPL mean ± std per task and method,
one table per noise level), ``summary.json`` (with the foundation-model accounting of
the whole run) and plots.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
import statistics
import sys
import tarfile
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from bklva.app.backends import Failed, LocalBackend
from bklva.app.episode import run_task, summary_dict
from bklva.app.registry import (
    AGENT_METHODS,
    METHOD_TITLES,  # noqa: F401  (the tables' method names, read by the benchmarks through here)
    METHODS,
    MODEL_METHODS,
    ModelOptions,
    Perception,
    agent_perception,
    build_model,
    build_perception,
    build_policy,
    check_perception,
)
from bklva.baselines.policies import ObjectListNoise, run_policy
from bklva.belief.objects import parse_existence
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.errors import BklvaError, ModelError, did_you_mean
from bklva.evaluation.metrics import optimal_length, spl
from bklva.evaluation.records import EpisodeWriter, result_row_problem
from bklva.limits import check_fields, option_name
from bklva.models.client import default_cache_dir
from bklva.models.secrets import redact_url
from bklva.outputs import appending, check_name, folder_lock, inside, read_json_lines, write_inside
from bklva.perception.noise import NoiseSpec, check_alone
from bklva.perception.oracle import NoiseModel
from bklva.tasks import make_world, resolve_sizes, task_spec
from tqdm import tqdm


@dataclass(frozen=True)
class EvalConfig:
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: int = 10
    noise_wrong: tuple[float, ...] = (0.0,)
    workers: int = 2
    out: str = "eval"
    max_steps: int = 200
    render: bool = True
    model: str | None = None  # the VLM (and the LLM, unless llm_model is given)
    llm_model: str | None = None
    base_url: str | None = None
    samples: int = 3
    cache_dir: str | None = None
    model_timeout: float = 60.0
    send_images: bool = True  # False for text-only model servers
    sizes: dict = field(default_factory=dict)
    confidence: float = 0.95  # P an atom needs to count as known (the evidence belief)
    assume_wrong: float | None = None  # the error rate bklva assumes; None: the oracle's true rate, 0.1 for models
    model_rate: float | None = None  # model requests per minute, all workers together; None: no limit
    # How the bklva agent perceives (bklva and bklva-vlm only; see bklva.app.registry.Perception):
    detector: str | None = None  # None: the perceiver's default
    pointer_url: str | None = None
    pointer_model: str | None = None
    pointer_path: str | None = None
    sam_path: str | None = None
    scripted_pointing: str | None = None
    noise: str | None = None  # the one noise specification (bklva.perception.noise); its wrong rate is noise_wrong's
    existence: str | None = None  # the existence rates bklva assumes (prior=P,miss=P,false=P); None: the detector's
    assume_sticky: float | None = None  # the stickiness bklva assumes; None: the perceiver's own

    def perception(self, method: str, seed: int = 0) -> Perception:
        """How the bklva agent of ``method`` (``bklva`` or ``bklva-vlm``) perceives in episode ``seed``."""
        pointing = self.scripted_pointing if self.noise is None else NoiseSpec.parse(self.noise).pointing_text(seed)
        return agent_perception(method, Perception(
            detector=self.detector, pointer_url=self.pointer_url, pointer_model=self.pointer_model,
            pointer_path=self.pointer_path, sam_path=self.sam_path, scripted_pointing=pointing,
            samples=self.samples, send_images=self.send_images, render=self.render))

    def models(self) -> ModelOptions:
        return ModelOptions(model=self.model, base_url=self.base_url, timeout=self.model_timeout,
                            cache_dir=self.cache_dir)


# EvalConfig's numbers -> their ranges in bklva.limits (the command line checks the same).
EVAL_RANGES = {"seeds": "seeds", "workers": "workers", "max_steps": "max_steps", "samples": "samples",
               "model_timeout": "model_timeout", "noise_wrong": "noise_wrong", "confidence": "confidence",
               "assume_wrong": "assume_wrong", "model_rate": "model_rate", "assume_sticky": "assume_sticky"}
# What an evaluation writes into its folder besides results.jsonl.
EVAL_WRITES = ("episodes", "plots", "results.json", "results.csv", "summary.md", "summary.json")
EVAL_OWNED = (*EVAL_WRITES, "index.html", "index_episodes")  # and what 'bklva report' adds
MAX_EPISODES = 1_000_000  # per evaluation: the job list is held in memory


def _rate_text(noise: float) -> str:
    """A rate as a key writes it: short where that is exact (``0.1``), all its digits where not
    (``0.1000001``), so two rates never share a key (and keys written before stay the same)."""
    short = f"{noise:g}"
    return short if float(short) == noise else repr(float(noise))


def episode_key(task: str, method: str, seed: int, noise: float) -> str:
    return f"{task}__{method}__s{seed}__n{_rate_text(noise)}"


# Fields of EvalConfig that do not change what an episode does: which episodes to run
# (they are in the key), where, how fast, and where the model cache lies.
_NOT_SETTINGS = frozenset({"tasks", "methods", "seeds", "noise_wrong", "workers", "out", "cache_dir", "model_timeout",
                           "model_rate"})
# Settings that shape only some methods' episodes (a random episode knows no model).
_MODEL_SETTINGS = {"model": MODEL_METHODS, "base_url": MODEL_METHODS, "send_images": MODEL_METHODS,
                   "samples": ("bklva-vlm",), "llm_model": ("caption-llm", "label-llm"),
                   "confidence": ("bklva", "bklva-vlm"), "assume_wrong": ("bklva", "bklva-vlm")}
# The perception options of the bklva agent: settings of its episodes only where given (so that
# the settings of episodes run without them, by an older bklva too, stay what they were).
_PERCEPTION_SETTINGS = ("detector", "pointer_url", "pointer_model", "pointer_path", "sam_path", "scripted_pointing",
                        "existence", "assume_sticky")


def episode_settings(cfg: EvalConfig, task: str, method: str) -> dict:
    """Everything besides the key that shapes one episode; a resumed run must ask for the same.

    Model settings count only for the methods that call a model (``--model`` does not change
    a ``random`` episode); the server is the one actually used (``$OPENAI_BASE_URL`` when
    ``--base-url`` is not given).
    """
    out = {}
    for name, value in asdict(cfg).items():
        if name in _NOT_SETTINGS or (name in _MODEL_SETTINGS and method not in _MODEL_SETTINGS[name]):
            continue
        if (name in _PERCEPTION_SETTINGS and (value is None or method not in AGENT_METHODS)) or (
                name == "noise" and value is None):
            continue
        if name == "sizes":
            value = dict(cfg.sizes.get(task) or {})
        elif name == "base_url":
            value = redact_url(value or os.environ.get("OPENAI_BASE_URL") or None)
        elif name == "pointer_url":
            value = redact_url(value)
        elif name == "llm_model":
            value = value or cfg.model
        out[name] = value
    return json.loads(json.dumps(out, sort_keys=True, default=str))  # the form it has when read back


def _settings_text(d: dict) -> str:
    return ", ".join(f"{k} {v!r}" for k, v in sorted(d.items())) or "none"


def check_resume(cfg: EvalConfig, done: dict[str, dict], jobs: list[tuple]) -> None:
    """Refuse to reuse finished episodes that were run with other settings than ``cfg`` asks for."""
    clash = []
    for t, m, s, n in jobs:
        row = done.get(episode_key(t, m, s, n))
        if row is None:
            continue
        want = episode_settings(cfg, t, m)
        if row.get("settings") != want:
            clash.append((row, want))
    if not clash:
        return
    row, want = clash[0]
    had = row.get("settings")
    if not isinstance(had, dict):
        what = "without a record of its settings (an older bklva)"
    else:
        diff = sorted(k for k in set(had) | set(want) if had.get(k) != want.get(k))
        what = "with " + "; ".join(f"{k} {had.get(k)!r} (now {want.get(k)!r})" for k in diff)
    raise BklvaError(f"{cfg.out} already holds {len(clash)} of these episodes, run {what}; "
                     "choose another --out, or rerun with the same settings to resume", path=None)


def check_config(cfg: EvalConfig) -> None:
    for t in cfg.tasks:
        task_spec(t)
    for m in cfg.methods:
        if m not in METHODS:
            raise BklvaError(f"unknown method {m!r}{did_you_mean(m, METHODS)}; methods: {', '.join(METHODS)}")
    if any(m in MODEL_METHODS for m in cfg.methods) and not cfg.model:
        raise BklvaError(f"methods {', '.join(m for m in cfg.methods if m in MODEL_METHODS)} need a model: --model NAME")
    check_fields(cfg, EVAL_RANGES)
    total = len(cfg.tasks) * len(cfg.methods) * len(cfg.noise_wrong) * cfg.seeds
    if total > MAX_EPISODES:
        raise BklvaError(f"that is {total:,} episodes; one evaluation runs at most {MAX_EPISODES:,}")
    if "bklva-vlm" in cfg.methods and not cfg.render:
        # Its perceiver finds objects in the rendered views; without them it would see nothing.
        raise BklvaError("method bklva-vlm needs the rendered views: drop --no-render")
    if not str(cfg.out).strip():
        raise BklvaError("--out needs a value (the evaluation's folder), got ''")
    for name, what in (("tasks", "task"), ("methods", "method"), ("noise_wrong", "rate")):
        items = getattr(cfg, name)
        if not items:
            raise BklvaError(f"{option_name(name)} names no {what}")
        twice = sorted({str(x) for x in items if items.count(x) > 1})
        if twice:
            raise BklvaError(f"{option_name(name)} names {', '.join(twice)} twice; each {what} runs once")
    if cfg.noise is not None:
        check_alone(NoiseSpec.parse(cfg.noise), 0, 0, cfg.scripted_pointing)
    for m in cfg.methods:
        if m in AGENT_METHODS:
            check_perception(cfg.perception(m))
    for task, sizes in cfg.sizes.items():
        if task in cfg.tasks:
            resolve_sizes(task_spec(task), sizes)


def task_sizes(tasks: tuple[str, ...], sizes: dict[str, int]) -> dict[str, dict[str, int]]:
    """``--size KEY=VALUE`` for a sweep: each size goes to every task of ``tasks`` that has it
    (checked as ``bklva run`` checks it); a size none of them has is an error."""
    specs = [task_spec(t) for t in tasks]
    if len(specs) == 1:
        resolve_sizes(specs[0], sizes)  # the very message of 'bklva run'
    known = sorted({k for spec in specs for k in spec.params})
    for key in sizes:
        if key not in known:
            raise BklvaError(f"none of the tasks {', '.join(tasks)} has a size {key!r}{did_you_mean(key, known)}; "
                             f"their sizes: {', '.join(known)}")
    out = {}
    for spec in specs:
        mine = {k: v for k, v in sizes.items() if k in spec.params}
        if mine:
            resolve_sizes(spec, mine)
            out[spec.name] = mine
    return out


def _models(cfg: EvalConfig):
    """The VLM and the LLM of the model methods (one client where no other LLM is named)."""
    options = cfg.models()
    vlm = build_model(options)
    llm = vlm if not cfg.llm_model else build_model(options, cfg.llm_model)
    return vlm, llm


def episode_dir(out, key: str) -> Path:
    """``OUT/episodes/KEY``, never through a link planted in the evaluation folder."""
    return inside(out, Path("episodes") / key, "the episode record")


def run_one(cfg: EvalConfig, task: str, method: str, seed: int, noise: float) -> dict:
    """One episode, recorded under OUT/episodes/<key>/; returns its result row."""
    key = episode_key(task, method, seed, noise)
    sizes = resolve_sizes(task_spec(task), cfg.sizes.get(task))
    t0 = time.perf_counter()
    if method in AGENT_METHODS:
        row, accounting, stuck = _run_agent(cfg, task, method, seed, noise, sizes)
        if stuck:  # the error row, complete but for where the episode's record lies and its time
            row.update({"episode_dir": f"episodes/{key}", "seconds": round(time.perf_counter() - t0, 3)})
            return row
    else:
        row, accounting = _run_baseline(cfg, task, method, seed, noise, sizes)
    row.update({"key": key, "method": method, "noise_wrong": noise, "episode_dir": f"episodes/{key}",
                "model_calls": accounting, "seconds": round(time.perf_counter() - t0, 3),
                "settings": episode_settings(cfg, task, method)})
    return row


def _run_agent(cfg: EvalConfig, task: str, method: str, seed: int, noise: float, sizes: dict):
    """The bklva agent's episode: ``(row, model accounting, False)``, or ``(error row, None, True)``
    where the model server failed and the episode is stuck."""
    out_dir = episode_dir(cfg.out, episode_key(task, method, seed, noise))
    oracle_noise = NoiseModel(noise, 0.0, seed) if cfg.noise is None else NoiseSpec.parse(cfg.noise).oracle(seed, noise)
    perceiver, server = build_perception(cfg.perception(method, seed), cfg.models(), oracle_noise)
    try:
        # overwrite: an episode of this key that is not in results.jsonl was cut by a kill.
        r = run_task(task, seed=seed, sizes=sizes, noise=oracle_noise, max_steps=cfg.max_steps,
                     render=cfg.render, out_dir=out_dir, perceiver=perceiver, overwrite=True,
                     confidence=cfg.confidence, assume_wrong=cfg.assume_wrong, pointing_server=server,
                     existence=None if cfg.existence is None else parse_existence(cfg.existence),
                     assume_sticky=cfg.assume_sticky)
    except ModelError as exc:
        if perceiver is None:
            raise
        # The model server failed: the episode is stuck, and its accounting says how.
        return _error_row(cfg, task, method, seed, noise, f"stuck: model error: {exc.message}",
                          _accounting(perceiver)), None, True
    finally:
        if server is not None:
            server.close()
    return summary_dict(r), _accounting(perceiver), False


def _accounting(perceiver) -> dict | None:
    accounting = getattr(perceiver, "accounting", None)
    return None if accounting is None else accounting.as_dict()


def _run_baseline(cfg: EvalConfig, task: str, method: str, seed: int, noise: float, sizes: dict):
    """A baseline's episode: ``(row, model accounting)``."""
    spec = task_spec(task)
    vlm = llm = None
    if method != "random":
        vlm, llm = _models(cfg)
    policy = build_policy(method, spec, vlm, llm, send_images=cfg.send_images)
    if cfg.noise is not None:  # the spec's misses and false points reach a baseline as its object list's
        n = NoiseSpec.parse(cfg.noise)
        policy.object_noise = ObjectListNoise(n.miss, n.false, n.bias, n.seed * 100_003 + seed)
    writer = EpisodeWriter(episode_dir(cfg.out, episode_key(task, method, seed, noise)),
                           {"task": task, "seed": seed, "sizes": sizes, "goal_text": spec.goal_text,
                            "goal": spec.goal_pddl, "perceiver": method, "method": method,
                            "noise": {"wrong": noise, "abstain": 0.0, **({"spec": cfg.noise} if cfg.noise else {})},
                            "max_steps": cfg.max_steps},
                           images=cfg.render, overwrite=True)
    env = RobotEnv(task, sizes, EnvConfig(render=cfg.render))
    try:
        ep = run_policy(policy, env, seed=seed, max_steps=cfg.max_steps, recorder=writer)
    finally:
        env.close()
    optimal = optimal_length(make_world(task, seed, sizes))
    row = {"task": task, "seed": seed, "sizes": sizes, "success": ep.success, "reason": ep.reason,
           "executed": len(ep.steps), "optimal": optimal, "spl": _rounded(spl(ep.success, optimal, len(ep.steps))),
           "planner_calls": 0, "planning_seconds": 0.0, "wall_seconds": round(ep.wall_seconds, 4), "replans": []}
    accounting = None
    writer_doc = row
    if method != "random":
        accounting = vlm.accounting.as_dict()
        if llm is not vlm:
            accounting = {k: round(v + llm.accounting.as_dict()[k], 3) for k, v in accounting.items()}
        writer_doc = dict(row, model_calls=accounting, model_replies=policy.replies[-100:])
    writer.summary(writer_doc)
    return row, accounting


def _done(path: Path) -> dict[str, dict]:
    """The finished episodes of ``results.jsonl`` by key (the last row of a key wins).

    A line cut short by a kill, or a row that is not a whole result (a field missing or of
    the wrong kind, a key that does not match its task, method, seed and rate), does not
    count as done: it is skipped and said so on stderr with its line, and that episode
    simply runs again.
    """
    rows: dict[str, dict] = {}
    if not path.exists() and not path.is_symlink():
        return rows
    bad: list[tuple[int, str]] = []
    for i, _line, row in read_json_lines(path, "the results"):
        why = str(row.message) if isinstance(row, BklvaError) else result_row_problem(row)
        if why is None and row["key"] != episode_key(row["task"], row["method"], row["seed"], row["noise_wrong"]):
            why = f"its key {row['key']!r} is not that of its task, method, seed and rate"
        if why is not None:
            bad.append((i, why))
            continue
        rows[row["key"]] = row
    if bad:
        lines = ", ".join(str(i) for i, _ in bad[:5]) + (", ..." if len(bad) > 5 else "")
        print(f"bklva: warning: {path}: skipped {len(bad)} bad line(s) ({lines}; line {bad[0][0]}: {bad[0][1]}); "
              "those episodes run again", file=sys.stderr, flush=True)
    return rows


def _error_row(cfg, task, method, seed, noise, reason: str, accounting: dict | None = None) -> dict:
    return {"key": episode_key(task, method, seed, noise), "task": task, "method": method, "seed": seed,
            "noise_wrong": noise, "success": False, "spl": 0.0, "executed": 0, "optimal": None,
            "reason": reason, "episode_dir": None, "model_calls": accounting,
            "settings": episode_settings(cfg, task, method)}


FAULT_EXIT_ENV = "BKLVA_FAULT_EXIT_ONCE"


def _fault_exit_once(key: str) -> None:
    """Fault injection for tests of lost and hung workers: where ``$BKLVA_FAULT_EXIT_ONCE`` names
    a folder holding a file ``KEY.exit``, the process that starts episode KEY removes the file
    and exits at once (``os._exit``), as a worker lost to a crash or a dead node would; with a
    file ``KEY.hang`` it removes the file and sleeps for an hour, as a hung worker would. The
    episode's next run finds no file and runs. Without the variable this does nothing."""
    folder = os.environ.get(FAULT_EXIT_ENV)
    if not folder:
        return
    for fault in ("exit", "hang"):
        try:
            (Path(folder) / f"{key}.{fault}").unlink()
        except OSError:
            continue
        if fault == "exit":
            os._exit(70)
        time.sleep(3600)


def _run_one_safe(cfg, task, method, seed, noise) -> dict:
    """The episode function of every backend: ``run_one``, with an error recorded as the episode's reason."""
    _fault_exit_once(episode_key(task, method, seed, noise))
    try:
        return run_one(cfg, task, method, seed, noise)
    except BklvaError as exc:
        # Recorded as a failed episode with its reason; the evaluation goes on.
        return _error_row(cfg, task, method, seed, noise, f"error: {exc}")
    except Exception as exc:  # a bug in one episode must not take the finished ones with it
        return _error_row(cfg, task, method, seed, noise, f"error: internal error: {type(exc).__name__}: {exc}")


def run_shipped(cfg, task, method, seed, noise) -> tuple[dict, bytes | None]:
    """``_run_one_safe`` on a worker that does not share the driver's disk: the episode is recorded
    in a temporary folder and comes back, packed, with its row (see :func:`unpack_episode`)."""
    with tempfile.TemporaryDirectory(prefix="bklva-episode-") as tmp:
        row = _run_one_safe(replace(cfg, out=tmp), task, method, seed, noise)
        folder = Path(tmp) / "episodes" / episode_key(task, method, seed, noise)
        if not folder.is_dir():
            return row, None
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=1) as tf:
            tf.add(folder, arcname=".")
        return row, buf.getvalue()


def unpack_episode(out: Path, key: str, blob: bytes) -> None:
    """Put a shipped episode folder at ``OUT/episodes/KEY`` in one step, replacing an earlier cut one."""
    target = episode_dir(out, check_name(key, "the episode key"))
    episodes = target.parent
    incoming = episodes / f".incoming-{key}-{os.getpid()}"
    try:
        episodes.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(incoming, ignore_errors=True)
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tf:
            tf.extractall(incoming, filter="data")  # members stay inside the folder
        if target.exists() or target.is_symlink():
            old = episodes / f".replaced-{key}-{os.getpid()}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(target, old)
            shutil.rmtree(old, ignore_errors=True)
        os.replace(incoming, target)
    except (OSError, tarfile.TarError) as exc:
        shutil.rmtree(incoming, ignore_errors=True)
        raise BklvaError(f"cannot write the episode record that came back from a worker: {exc}",
                         path=str(target)) from None


def _append_newline_if_cut(path: Path) -> None:
    """A line cut by a kill has no newline; the next row must not be glued to it."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() == 0:
                return
            fh.seek(-1, os.SEEK_END)
            cut = fh.read(1) != b"\n"
    except FileNotFoundError:
        return
    if cut:
        with open(path, "ab") as fh:
            fh.write(b"\n")


def _for_workers(cfg: EvalConfig) -> EvalConfig:
    """``cfg`` as workers elsewhere must see it: paths absolute, and what the driver's environment
    decides (the model server, the cache folder) decided here, so every node runs the same episode."""
    return replace(cfg, out=str(Path(cfg.out).resolve()),
                   base_url=cfg.base_url or os.environ.get("OPENAI_BASE_URL") or None,
                   cache_dir=str(Path(cfg.cache_dir or default_cache_dir()).resolve()))


def _run_jobs(cfg: EvalConfig, backend, jobs: list[tuple], skipped: int, done: dict, ran: list, progress: bool) -> None:
    """Run ``jobs`` on ``backend`` (entered), appending each row to ``results.jsonl`` as it ends."""
    out = Path(cfg.out)
    results_path = out / "results.jsonl"
    bar = None
    if progress:
        if jobs and backend.name != "local":
            print(f"bklva: running on {backend.describe()}", file=sys.stderr, flush=True)
        bar = tqdm(total=len(jobs), desc="episodes", unit="ep", file=sys.stderr, dynamic_ncols=True,
                   initial=0, postfix={"skipped (done)": skipped} if skipped else None)
    _append_newline_if_cut(results_path)
    retried = 0
    with appending(out, "results.jsonl", "the results") as fh:
        def record(row: dict) -> None:
            try:
                fh.write(json.dumps(row, default=str) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            except OSError as exc:  # a full disk: the rows before this one are whole, this one runs again
                raise BklvaError(f"cannot write the results: {exc.strerror or exc}", path=str(results_path)) from None
            done[row["key"]] = row
            ran.append(row)
            if bar is not None:
                bar.update(1)

        def on_retry(r) -> None:
            nonlocal retried
            retried += 1
            msg = f"bklva: warning: episode {episode_key(*jobs[r.index])}: run {r.attempt} failed ({r.reason}); running it again"
            if bar is not None:
                bar.set_postfix({"retried": retried}, refresh=False)
                bar.write(msg, file=sys.stderr)
            else:
                print(msg, file=sys.stderr, flush=True)

        if jobs:
            ships = backend.name != "local" and not getattr(backend, "shared_out", False)
            if backend.name == "local":
                fn, wcfg = _run_one_safe, cfg
            else:
                fn, wcfg = (run_shipped if ships else _run_one_safe), _for_workers(cfg)
            for i, outcome in backend.map(fn, [(wcfg, *job) for job in jobs], rate_per_minute=cfg.model_rate,
                                          on_retry=on_retry):
                if isinstance(outcome, Failed):
                    record(_error_row(cfg, *jobs[i], f"error: {outcome.reason}"))
                    continue
                if ships:
                    row, blob = outcome
                    if blob is not None:
                        unpack_episode(out, row["key"], blob)
                else:
                    row = outcome
                record(row)
    if bar is not None:
        bar.close()


def run_eval(cfg: EvalConfig, *, progress: bool = True, backend=None) -> list[dict]:
    """Run every episode ``cfg`` asks for that ``cfg.out`` does not already hold; returns all its rows.

    ``backend`` runs the episodes (``bklva.app.backends``): by default a
    ``LocalBackend(cfg.workers)``; a ``RayBackend`` runs them as Ray tasks. Whichever runs
    them, this process alone writes ``results.jsonl`` (one line per episode, synced as it
    ends) and the tables, so a sweep begun on one backend can be resumed on another.
    With a ``RayBackend`` each episode's record comes back to ``OUT/episodes/`` from the
    worker, unless ``backend.shared_out`` says that ``OUT`` is a folder every node shares
    (then workers write there themselves). An episode that failed every attempt on a worker
    is recorded as an error with the reason.

    Raises BklvaError for bad settings, for an output folder that holds the same episodes run
    with other settings, and when model methods ran and not one model call was answered.
    """
    check_config(cfg)
    backend = backend if backend is not None else LocalBackend(cfg.workers)
    out = Path(cfg.out)
    _check_eval_dir(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BklvaError(f"cannot create the output folder: {exc.strerror}", path=str(out)) from None
    with folder_lock(out, "the evaluation folder"):  # a second 'bklva eval --out' here is refused
        return _run_eval_locked(cfg, out, backend, progress)


def _check_eval_dir(out: Path) -> None:
    """An evaluation folder is new, empty, or an earlier evaluation's (it has results.jsonl, or
    only what an evaluation writes); a folder of other files is never written into."""
    if not out.is_dir() or (out / "results.jsonl").exists() or (out / "results.jsonl").is_symlink():
        return
    try:
        foreign = sorted(p.name for p in out.iterdir() if p.name not in EVAL_OWNED)
    except OSError as exc:
        raise BklvaError(f"cannot read the output folder: {exc.strerror}", path=str(out)) from None
    if foreign:
        raise BklvaError(f"the folder holds other files ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}) "
                         "and no results.jsonl: it is not an earlier evaluation; choose another --out", path=str(out))


def _run_eval_locked(cfg: EvalConfig, out: Path, backend, progress: bool) -> list[dict]:
    results_path = inside(out, "results.jsonl", "the results")
    done = _done(results_path)
    wanted = [(t, m, s, n) for t in cfg.tasks for m in cfg.methods for n in cfg.noise_wrong for s in range(cfg.seeds)]
    check_resume(cfg, done, wanted)
    jobs = [job for job in wanted if episode_key(*job) not in done]
    for name in EVAL_WRITES:  # a link planted in the folder is refused before any episode runs
        inside(out, name, name)
    for job in jobs:
        episode_dir(out, episode_key(*job))
    ran: list[dict] = []
    with contextlib.ExitStack() as stack:
        if jobs:
            stack.enter_context(backend)  # a Ray that cannot start is one error, results.jsonl untouched
        _run_jobs(cfg, backend, jobs, len(wanted) - len(jobs), done, ran, progress)
    rows = sorted((r for r in done.values() if r.get("task") in cfg.tasks and r.get("method") in cfg.methods
                   and r.get("noise_wrong") in cfg.noise_wrong and isinstance(r.get("seed"), int)
                   and 0 <= r["seed"] < cfg.seeds),
                  key=lambda r: (r["task"], r["method"], r["noise_wrong"], r["seed"]))
    write_outputs(cfg, rows)
    check_model_calls(ran)
    return rows


def check_model_calls(rows: list[dict]) -> None:
    """A run whose model episodes got not one answer from the model measured nothing: say so."""
    model_rows = [r for r in rows if r.get("method") in MODEL_METHODS]
    if not model_rows:
        return
    acc = total_accounting(model_rows)
    if acc.get("calls", 0) + acc.get("cache_hits", 0) > 0:
        return
    first = next((r["reason"] for r in model_rows if str(r.get("reason", "")).find("error") >= 0), model_rows[0]["reason"])
    raise BklvaError(f"every model call failed ({len(model_rows)} model episodes, {int(acc.get('failures', 0))} failed "
                     f"calls); the results are recorded but measure nothing. First: {first}")


def _rounded(x: float | None) -> float | None:
    return None if x is None else round(x, 4)


def aggregate(rows: list[dict]) -> dict:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["method"], r["noise_wrong"]), []).append(r)
    out = {}
    for k, rs in sorted(groups.items()):
        # SPL is None for a success whose optimum timed out: left out of the mean, counted in spl_na
        spls = [float(r["spl"]) for r in rs if r.get("spl") is not None]
        out[k] = {"n": len(rs), "success_rate": sum(bool(r["success"]) for r in rs) / len(rs),
                  "spl_mean": statistics.mean(spls) if spls else float("nan"),
                  "spl_std": statistics.pstdev(spls) if len(spls) > 1 else 0.0,
                  "spl_na": len(rs) - len(spls),
                  # Successes whose final belief held some goal atom with the wrong value: luck, not knowledge.
                  "lucky": sum(1 for r in rs if r.get("lucky")),
                  "looks_again_mean": statistics.mean(float(r.get("looks_again") or 0) for r in rs),
                  "model_requests_per_step": _requests_per_step(rs)}
    return out


def _requests_per_step(rows: list[dict]) -> float | None:
    """Model requests (sent, or answered by the cache) per executed step; None without steps or requests."""
    steps = sum(int(r.get("executed") or 0) for r in rows)
    asked = sum(int((r.get("model_calls") or {}).get(k) or 0) for r in rows for k in ("calls", "cache_hits"))
    return round(asked / steps, 3) if steps and asked else None


def total_accounting(rows: list[dict]) -> dict:
    total: dict[str, float] = {}
    for r in rows:
        for k, v in (r.get("model_calls") or {}).items():
            total[k] = round(total.get(k, 0) + v, 3)
    return total


def summary_markdown(cfg: EvalConfig, rows: list[dict]) -> str:
    agg = aggregate(rows)
    lines = [f"# Evaluation: {', '.join(cfg.tasks)}", "",
             f"{len(rows)} episodes; seeds 0-{cfg.seeds - 1}; success rate and SPL mean ± std (population std over seeds).", ""]
    for noise in cfg.noise_wrong:
        lines.append(f"## Oracle wrong-answer rate {noise:g}" if len(cfg.noise_wrong) > 1 or noise else "## Results")
        lines.append("")
        head = "| method | " + " | ".join(f"{t} success | {t} SPL | {t} lucky" for t in cfg.tasks) + " |"
        lines += [head, "|---|" + "---:|---:|---:|" * len(cfg.tasks)]
        for m in cfg.methods:
            cells = []
            for t in cfg.tasks:
                a = agg.get((t, m, noise))
                cells += ["-", "-", "-"] if a is None else [f"{100 * a['success_rate']:.0f}%",
                                                            f"{a['spl_mean']:.2f} ± {a['spl_std']:.2f}", str(a["lucky"])]
            lines.append(f"| {METHOD_TITLES.get(m, m)} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["\"lucky\": successes with a wrong belief - the goal holds in the world, but the agent's final belief held "
              "some atom of the goal with the wrong value.", ""]
    acc = total_accounting(rows)
    if acc:
        lines += ["## Foundation-model calls", "", "| " + " | ".join(acc) + " |", "|" + "---:|" * len(acc),
                  "| " + " | ".join(str(v) for v in acc.values()) + " |", ""]
    fails: dict[str, int] = {}
    for r in rows:
        if not r["success"]:
            why = r["reason"].split(":")[0]
            fails[f"{r['method']}: {why}"] = fails.get(f"{r['method']}: {why}", 0) + 1
    if fails:
        lines += ["## Why episodes failed", ""] + [f"- {k}: {v}" for k, v in sorted(fails.items())] + [""]
    return "\n".join(lines)


def write_outputs(cfg: EvalConfig, rows: list[dict]) -> None:
    out = Path(cfg.out)
    write_inside(out, "results.json", json.dumps(rows, indent=1, default=str) + "\n", "results.json")
    fields = ["task", "method", "noise_wrong", "seed", "success", "lucky", "spl", "executed", "optimal", "looks_again",
              "planner_calls",
              "planning_seconds", "wall_seconds", "reason", "episode_dir"]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    write_inside(out, "results.csv", buf.getvalue(), "results.csv")
    write_inside(out, "summary.md", summary_markdown(cfg, rows), "summary.md")
    agg = aggregate(rows)
    write_inside(out, "summary.json", json.dumps(
        {"config": {**asdict(cfg), "base_url": redact_url(cfg.base_url), "pointer_url": redact_url(cfg.pointer_url)},
         "groups": [{"task": t, "method": m, "noise_wrong": n, **v} for (t, m, n), v in agg.items()],
         "model_calls": {**total_accounting(rows), "requests_per_step": _requests_per_step(rows)}},
        indent=1, default=str) + "\n", "summary.json")
    plot(cfg, agg, inside(out, "plots", "the plots"))


def _save(fig, path: Path) -> None:
    """A figure as PNG, written in one step like every other output (never onto a folder)."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    write_inside(path.parent, path.name, buf.getvalue(), f"plot {path.name}")


def plot(cfg: EvalConfig, agg: dict, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BklvaError(f"cannot create the plots folder: {exc.strerror}", path=str(folder)) from None
    written = []
    noise0 = cfg.noise_wrong[0]
    fig, axes = plt.subplots(1, 2, figsize=(max(6, 2.2 * len(cfg.tasks) * 2), 3.6))
    width = 0.8 / max(1, len(cfg.methods))
    for ax, metric, title in ((axes[0], "success_rate", "success rate"), (axes[1], "spl_mean", "SPL")):
        for i, m in enumerate(cfg.methods):
            vals = [agg.get((t, m, noise0), {}).get(metric, 0.0) for t in cfg.tasks]
            errs = [agg.get((t, m, noise0), {}).get("spl_std", 0.0) if metric == "spl_mean" else 0.0 for t in cfg.tasks]
            ax.bar([x + i * width for x in range(len(cfg.tasks))], vals, width, yerr=errs, label=METHOD_TITLES.get(m, m),
                   capsize=2)
        ax.set_xticks([x + width * (len(cfg.methods) - 1) / 2 for x in range(len(cfg.tasks))])
        ax.set_xticklabels(cfg.tasks, rotation=15, fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{title} (wrong-answer rate {noise0:g})")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    p = folder / "tasks.png"
    _save(fig, p)
    plt.close(fig)
    written.append(p)
    if len(cfg.noise_wrong) > 1:
        fig, axes = plt.subplots(2, len(cfg.tasks), figsize=(3.2 * len(cfg.tasks), 5.6), squeeze=False)
        for j, t in enumerate(cfg.tasks):
            for row, metric, label in ((0, "success_rate", "success rate"), (1, "spl_mean", "SPL")):
                ax = axes[row][j]
                for m in cfg.methods:
                    ys = [agg.get((t, m, n), {}).get(metric, float("nan")) for n in cfg.noise_wrong]
                    ax.plot(cfg.noise_wrong, ys, marker="o", label=METHOD_TITLES.get(m, m))
                ax.set_ylim(-0.03, 1.05)
                ax.set_xlabel("perceiver wrong-answer rate")
                ax.set_ylabel(label)
                if row == 0:
                    ax.set_title(t, fontsize=9)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        p = folder / "noise.png"
        _save(fig, p)
        plt.close(fig)
        written.append(p)
    return written
