"""``bklva eval``: every (task, method, seed, noise) episode, in parallel, resumable.

Each finished episode is appended to ``OUT/results.jsonl`` the moment it ends (and
its step-by-step record lies in ``OUT/episodes/<key>/``), so a rerun skips what is done
and a killed run loses nothing. At the end come ``results.json``, ``results.csv``,
``summary.md`` (the paper's table: success rate and SPL mean ± std per task and method,
one table per noise level), ``summary.json`` (with the foundation-model accounting of
the whole run) and plots.
"""

from __future__ import annotations

import csv
import io
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

from bklva.errors import BklvaError, did_you_mean
from bklva.outputs import write_atomic

ORACLE_METHODS = ("bklva", "random")
MODEL_METHODS = ("bklva-vlm", "vlm-e2e", "caption-llm", "label-llm")
METHODS = ORACLE_METHODS + MODEL_METHODS
METHOD_TITLES = {
    "random": "Random", "vlm-e2e": "VLM End-to-End", "caption-llm": "VLM (Captioning) + LLM",
    "label-llm": "VLM (Labeling) + LLM", "bklva": "bklva (oracle perceiver)", "bklva-vlm": "bklva (VLM perceiver)",
}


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


def episode_key(task: str, method: str, seed: int, noise: float) -> str:
    return f"{task}__{method}__s{seed}__n{noise:g}"


def check_config(cfg: EvalConfig) -> None:
    from bklva.tasks import task_spec

    for t in cfg.tasks:
        task_spec(t)
    for m in cfg.methods:
        if m not in METHODS:
            raise BklvaError(f"unknown method {m!r}{did_you_mean(m, METHODS)}; methods: {', '.join(METHODS)}")
    if any(m in MODEL_METHODS for m in cfg.methods) and not cfg.model:
        raise BklvaError(f"methods {', '.join(m for m in cfg.methods if m in MODEL_METHODS)} need a model: --model NAME")
    if cfg.seeds < 1 or cfg.workers < 1:
        raise BklvaError("--seeds and --workers must be at least 1")
    for p in cfg.noise_wrong:
        if not 0.0 <= p <= 1.0:
            raise BklvaError(f"--noise-wrong values must be probabilities in [0, 1], got {p}")


def _models(cfg: EvalConfig):
    from bklva.models.client import OpenAIChat
    from bklva.models.types import ModelConfig

    vlm = OpenAIChat(ModelConfig(model=cfg.model, base_url=cfg.base_url, cache_dir=cfg.cache_dir, timeout=cfg.model_timeout))
    llm = vlm if not cfg.llm_model else OpenAIChat(ModelConfig(model=cfg.llm_model, base_url=cfg.base_url,
                                                               cache_dir=cfg.cache_dir, timeout=cfg.model_timeout))
    return vlm, llm


def run_one(cfg: EvalConfig, task: str, method: str, seed: int, noise: float) -> dict:
    """One episode, recorded under OUT/episodes/<key>/; returns its result row."""
    from bklva.baselines.policies import (
        CaptionLLM,
        LabelLLM,
        RandomPolicy,
        VLMEndToEnd,
        run_policy,
    )
    from bklva.envs.robot import EnvConfig, RobotEnv
    from bklva.evaluation.episode import run_task, summary_dict
    from bklva.evaluation.metrics import optimal_length, spl
    from bklva.evaluation.records import EpisodeWriter
    from bklva.perception.oracle import NoiseModel
    from bklva.tasks import make_world, resolve_sizes, task_spec

    key = episode_key(task, method, seed, noise)
    out_dir = Path(cfg.out) / "episodes" / key
    spec = task_spec(task)
    sizes = resolve_sizes(spec, cfg.sizes.get(task))
    accounting = None
    t0 = time.perf_counter()
    if method in ("bklva", "bklva-vlm"):
        perceiver = None
        if method == "bklva-vlm":
            from bklva.perception.vlm import VLMConfig, VLMPerceiver

            vlm, _ = _models(cfg)
            perceiver = VLMPerceiver(vlm, config=VLMConfig(samples=cfg.samples, send_images=cfg.send_images))
        r = run_task(task, seed=seed, sizes=sizes, noise=NoiseModel(noise, 0.0, seed), max_steps=cfg.max_steps,
                     render=cfg.render, out_dir=out_dir, perceiver=perceiver, overwrite=True)
        row = summary_dict(r)
        if perceiver is not None:
            accounting = perceiver.accounting.as_dict()
    else:
        if method == "random":
            policy = RandomPolicy()
        else:
            vlm, llm = _models(cfg)
            kw = {"send_images": cfg.send_images}
            policy = {"vlm-e2e": lambda: VLMEndToEnd(vlm, spec.goal_text, spec.goal_pddl, **kw),
                      "caption-llm": lambda: CaptionLLM(vlm, llm, spec.goal_text, spec.goal_pddl, **kw),
                      "label-llm": lambda: LabelLLM(vlm, llm, spec.goal_text, spec.goal_pddl, samples=1, **kw)}[method]()
        writer = EpisodeWriter(out_dir, {"task": task, "seed": seed, "sizes": sizes, "goal_text": spec.goal_text,
                                         "goal": spec.goal_pddl, "perceiver": method, "method": method,
                                         "noise": {"wrong": noise, "abstain": 0.0}, "max_steps": cfg.max_steps},
                               images=cfg.render, overwrite=True)
        env = RobotEnv(task, sizes, EnvConfig(render=cfg.render))
        try:
            ep = run_policy(policy, env, seed=seed, max_steps=cfg.max_steps, recorder=writer)
        finally:
            env.close()
        optimal = optimal_length(make_world(task, seed, sizes))
        row = {"task": task, "seed": seed, "sizes": sizes, "success": ep.success, "reason": ep.reason,
               "executed": len(ep.steps), "optimal": optimal, "spl": round(spl(ep.success, optimal, len(ep.steps)), 4),
               "planner_calls": 0, "planning_seconds": 0.0, "wall_seconds": round(ep.wall_seconds, 4), "replans": []}
        writer_doc = row
        if method != "random":
            accounting = vlm.accounting.as_dict()
            if llm is not vlm:
                accounting = {k: round(v + llm.accounting.as_dict()[k], 3) for k, v in accounting.items()}
            writer_doc = dict(row, model_calls=accounting, model_replies=policy.replies[-100:])
        writer.summary(writer_doc)
    row.update({"key": key, "method": method, "noise_wrong": noise, "episode_dir": f"episodes/{key}",
                "model_calls": accounting, "seconds": round(time.perf_counter() - t0, 3)})
    return row


def _done(path: Path) -> dict[str, dict]:
    rows: dict[str, dict] = {}
    if not path.exists():
        return rows
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill: that episode simply runs again
            rows[row["key"]] = row
    return rows


def _run_one_safe(cfg, task, method, seed, noise) -> dict:
    try:
        return run_one(cfg, task, method, seed, noise)
    except BklvaError as exc:
        # Recorded as a failed episode with its reason; the evaluation goes on.
        return {"key": episode_key(task, method, seed, noise), "task": task, "method": method, "seed": seed,
                "noise_wrong": noise, "success": False, "spl": 0.0, "executed": 0, "optimal": None,
                "reason": f"error: {exc}", "episode_dir": None, "model_calls": None}


def run_eval(cfg: EvalConfig, *, progress: bool = True) -> list[dict]:
    check_config(cfg)
    out = Path(cfg.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BklvaError(f"cannot create the output folder: {exc.strerror}", path=str(out)) from None
    results_path = out / "results.jsonl"
    done = _done(results_path)
    jobs = [(t, m, s, n) for t in cfg.tasks for m in cfg.methods for n in cfg.noise_wrong for s in range(cfg.seeds)
            if episode_key(t, m, s, n) not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="episodes", unit="ep", file=sys.stderr, dynamic_ncols=True,
                   initial=0, postfix={"skipped (done)": len(done)} if done else None)
    with open(results_path, "a", encoding="utf-8") as fh:
        def record(row: dict) -> None:
            fh.write(json.dumps(row, default=str) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            done[row["key"]] = row
            if bar is not None:
                bar.update(1)

        if cfg.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                record(_run_one_safe(cfg, *job))
        else:
            with ProcessPoolExecutor(max_workers=cfg.workers) as pool:
                futures = [pool.submit(_run_one_safe, cfg, *job) for job in jobs]
                for fut in as_completed(futures):
                    record(fut.result())
    if bar is not None:
        bar.close()
    rows = sorted((r for r in done.values() if r["task"] in cfg.tasks and r["method"] in cfg.methods
                   and r["noise_wrong"] in cfg.noise_wrong and r["seed"] < cfg.seeds),
                  key=lambda r: (r["task"], r["method"], r["noise_wrong"], r["seed"]))
    write_outputs(cfg, rows)
    return rows


def aggregate(rows: list[dict]) -> dict:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["method"], r["noise_wrong"]), []).append(r)
    out = {}
    for k, rs in sorted(groups.items()):
        spls = [float(r["spl"]) for r in rs]
        out[k] = {"n": len(rs), "success_rate": sum(bool(r["success"]) for r in rs) / len(rs),
                  "spl_mean": statistics.mean(spls), "spl_std": statistics.pstdev(spls) if len(spls) > 1 else 0.0}
    return out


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
        head = "| method | " + " | ".join(f"{t} success | {t} SPL" for t in cfg.tasks) + " |"
        lines += [head, "|---|" + "---:|---:|" * len(cfg.tasks)]
        for m in cfg.methods:
            cells = []
            for t in cfg.tasks:
                a = agg.get((t, m, noise))
                cells += ["-", "-"] if a is None else [f"{100 * a['success_rate']:.0f}%", f"{a['spl_mean']:.2f} ± {a['spl_std']:.2f}"]
            lines.append(f"| {METHOD_TITLES.get(m, m)} | " + " | ".join(cells) + " |")
        lines.append("")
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
    write_atomic(out / "results.json", json.dumps(rows, indent=1, default=str) + "\n", "results.json")
    fields = ["task", "method", "noise_wrong", "seed", "success", "spl", "executed", "optimal", "planner_calls",
              "planning_seconds", "wall_seconds", "reason", "episode_dir"]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    write_atomic(out / "results.csv", buf.getvalue(), "results.csv")
    write_atomic(out / "summary.md", summary_markdown(cfg, rows), "summary.md")
    agg = aggregate(rows)
    write_atomic(out / "summary.json", json.dumps(
        {"config": asdict(cfg), "groups": [{"task": t, "method": m, "noise_wrong": n, **v} for (t, m, n), v in agg.items()],
         "model_calls": total_accounting(rows)}, indent=1, default=str) + "\n", "summary.json")
    plot(cfg, agg, out / "plots")


def plot(cfg: EvalConfig, agg: dict, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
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
    fig.savefig(p, dpi=110)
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
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written
