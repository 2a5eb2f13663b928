"""Baseline policies and the episode loop they share.

A baseline has no belief to know the goal by, so the loop ends its episode as the
paper's environment does: success as soon as the task's goal holds in the world,
failure at the step limit, on an illegal transition, or when the policy stops (no
action, or an unreadable plan). Closed-loop planners are asked again after every step,
as in the reference implementation, and the first action of each plan is executed.

The baselines take the simulator's list of visible objects (names, types, descriptions)
as the reference implementation does: they read it from the environment's oracle channel
(``needs_oracle``; ``run_policy`` connects them), never from the observation. Under a noise
specification (``bklva eval --noise``) that list is a detector's: ``ObjectListNoise`` leaves
objects out of it and adds phantoms, as the pointing noise does to the bklva agent's detections.
"""

from __future__ import annotations

import hashlib
import itertools
import time
from dataclasses import dataclass

import numpy as np

from bklva.agent.robot import RobotEpisode, StepRecord
from bklva.baselines.actions import (
    paper_actions,
    format_action,
    options_text,
    parse_plan,
    type_hierarchy,
)
from bklva.errors import BklvaError, ModelError
from bklva.models.types import ChatModel
from bklva.observation import OracleChannel
from bklva.perception.vlm import VLMConfig, VLMPerceiver, image_data_url, question_text
from bklva.tasks import robot_domain
from bklva.tasks.predicates import PREDICATES
from bklva.tasks.world import ROBOT


@dataclass(frozen=True)
class _Known:
    """What a baseline's record shows in place of a belief: the objects it has seen."""

    objects: tuple
    known_true: frozenset = frozenset()
    known_false: frozenset = frozenset()


@dataclass(frozen=True)
class _Obj:
    name: str


@dataclass(frozen=True)
class ObjectListNoise:
    """A baseline's object list as a noisy detector gives it, at each step (one image each):
    an object is left out with probability ``miss`` (and in every step with probability
    ``bias``), and ``false`` phantoms of a type in view are added. Every draw is a function
    of ``seed``, the step and the object, so an episode is the same however often it runs."""

    miss: float = 0.0
    false: int = 0
    bias: float = 0.0
    seed: int = 0

    def apply(self, objects: dict[str, tuple[str, str]], step: int) -> dict[str, tuple[str, str]]:
        out = {n: v for n, v in objects.items()
               if not (self.bias and _unit(self.seed, "bias", n) < self.bias)
               and not (self.miss and _unit(self.seed, "miss", step, n) < self.miss)}
        kinds = sorted({t for t, _ in objects.values()})
        for k in range(self.false if kinds else 0):
            typ = kinds[int(_unit(self.seed, "false", step, k) * len(kinds))]
            out[f"phantom{step}x{k}"] = (typ, f"a {typ}")
        return out


def _unit(*parts) -> float:
    """A uniform draw in [0, 1) that is a function of ``parts`` only."""
    h = hashlib.sha256("\x1f".join(map(str, parts)).encode()).digest()
    return int.from_bytes(h[:8], "big") / 2.0 ** 64


class Policy:
    """``reset(obs)`` at the start, ``act()`` for the next ground action (None: stop), ``observe``."""

    name = "policy"
    stop_reason = "the policy stopped"
    needs_oracle = True  # the simulator's object list
    object_noise: ObjectListNoise | None = None  # how that list errs, under a noise specification

    def __init__(self) -> None:
        self.types: dict[str, str] = {ROBOT: "robot"}
        self.descriptions: dict[str, str] = {}
        self.history: list[str] = []
        self._channel: OracleChannel | None = None

    def connect(self, channel: OracleChannel) -> None:
        self._channel = channel

    @property
    def visible(self) -> dict[str, tuple[str, str]]:
        """The objects in view now (name -> type, description), from the oracle channel."""
        view = None if self._channel is None else self._channel.view
        if view is None:
            raise BklvaError("a baseline reads the simulator's object list: connect it to the environment's "
                             "oracle channel first")
        if self.object_noise is not None:
            return self.object_noise.apply(dict(view.objects), len(self.history))
        return dict(view.objects)

    def reset(self, obs, seed: int) -> None:
        self.types = {ROBOT: "robot"}
        self.history = []
        self._see(obs)

    def _see(self, obs) -> None:
        for name, (typ, desc) in self.visible.items():
            self.types[name] = typ
            self.descriptions[name] = desc

    def observe(self, action: str, obs) -> None:
        self.history.append(action)
        self._see(obs)

    def act(self) -> str | None:
        raise NotImplementedError


class RandomPolicy(Policy):
    """Uniform over the type-valid grounded actions over the objects seen so far."""

    name = "random"

    def reset(self, obs, seed: int) -> None:
        super().reset(obs, seed)
        self.rng = np.random.default_rng(seed)

    def act(self) -> str | None:
        domain = robot_domain()
        names = sorted(self.types)
        choices = []
        for a in paper_actions(domain):
            pools = [[n for n in names if domain.is_subtype(self.types[n], t)] for _, t in a.params]
            choices.extend("(" + " ".join((a.name, *combo)) + ")" for combo in itertools.product(*pools))
        if not choices:
            return None
        return choices[int(self.rng.integers(len(choices)))]


LLM_PLANNER = """You are highly skilled in robotic task planning, breaking down intricate and long-term tasks into distinct primitive actions.
Consider the following skills a robotic agent can perform. Note that each of these skills takes the form of a `ParameterizedOption` and may have both discrete arguments (indicated by the `types` field, referring to objects of particular types),
as well as continuous arguments (indicated by `params_space` field, which is formatted as `Box([<param1_lower_bound>, <param2_lower_bound>, ...], [<param1_upper_bound>, <param2_upper_bound>, ...], (<number_of_params>,), <datatype_of_all_params>)`).

{options}

Preconditions indicate the properties of the scene that must be true for you to execute an action. The effects are what will happen to the scene when you execute the actions.
You are only allowed to use the provided skills. It's essential to stick to the format of these basic skills. When creating a plan, replace
the arguments of each skill with specific items or continuous parameters. You can first describe the provided scene and what it indicates about the provided
task objects to help you come up with a plan.

Here is a list of objects present in this scene for this task, along with their type (formatted as <object_name>:<type_name>):
{typed_objects}

And here are the available types (formatted in PDDL style as `<type_name1> <type_name2>... - <parent_type_name>`). You can infer a hierarchy of types via this:
{type_hierarchy}

Here is the current state of the scene:
{state_str}

Finally, here is an expression corresponding to the current task goal that must be achieved:
{goal_str}

Here is the history of actions executed so far (if any):
{action_history}

Please return a plan that achieves the provided goal from the current state.
Please provide your output in the following format:
1. First write "Explanation of scene + your reasoning" followed by your explanation
2. Then write "Plan:" on a new line
3. Then write each action on a new line in EXACTLY this format (no numbers, no code blocks, no extra formatting):
skill_name(object1:type1, object2:type2)[param1, param2]

Do not include any numbers, bullet points, code blocks, or other formatting. Just write the plan exactly as shown above."""

VLM_PLANNER = """You are highly skilled in robotic task planning, breaking down intricate and long-term tasks into distinct primitive actions.
Consider the following skills a robotic agent can perform. Note that each of these skills takes the form of a `ParameterizedOption` and may have both discrete arguments (indicated by the `types` field, referring to objects of particular types),
as well as continuous arguments (indicated by `params_space` field, which is formatted as `Box([<param1_lower_bound>, <param2_lower_bound>, ...], [<param1_upper_bound>, <param2_upper_bound>, ...], (<number_of_params>,), <datatype_of_all_params>)`).

{options}

You are only allowed to use the provided skills. It's essential to stick to the format of these basic skills. When creating a plan, replace
the arguments of each skill with specific items or continuous parameters. You can first describe the provided scene and what it indicates about the provided
task objects to help you come up with a plan.

Here is a list of objects present in this scene for this task, along with their type (formatted as <object_name>: <type_name>):
{typed_objects}

And here are the available types (formatted in PDDL style as `<type_name1> <type_name2>... - <parent_type_name>`). You can infer a hierarchy of types via this:
{type_hierarchy}

Finally, here is an expression corresponding to the current task goal that must be achieved:
{goal_str}

Here is the history of actions executed so far (if any):
{action_history}

Please return a plan that achieves the provided goal from an initial state depicted by the image(s) below.
IMPORTANT: You must follow this EXACT format (including exact spacing and newlines):

Explanation of scene + your reasoning
<your explanation here>

Plan:
<action1>
<action2>
...

Each action must be in this exact format with no extra spaces or formatting:
skill_name(object1:type1, object2:type2)[param1, param2]

CRITICAL:
- Do not add any numbers, bullet points, asterisks, or code blocks
- Do not add any extra newlines between actions
- Write "Plan:" exactly like that, with the colon and one newline after
- Each action must be on its own line with no extra formatting"""

CAPTION = ("Describe what the robot's camera images show, for someone planning the robot's next actions: every object, "
           "where it is (on or inside what), which drawers are open, what the robot holds, and anything you can see "
           "inside containers. Use the object names {names}. One short paragraph.")


class _ModelPolicy(Policy):
    def __init__(self, goal_text: str, goal_pddl: str, *, history_images: int = 2, send_images: bool = True):
        super().__init__()
        # Text-only servers drop a message whose content is a list of parts: send plain text to them.
        self.send_images = send_images
        self.goal_str = f"{goal_text}\n{goal_pddl}"
        self.history_images = history_images
        self.frames: list[list[str]] = []
        self.stop_reason = "the model gave no plan"
        self.replies: list[dict] = []

    def reset(self, obs, seed: int) -> None:
        super().reset(obs, seed)
        self.frames = [[image_data_url(c.rgb) for c in obs.cameras]]
        self.obs = obs

    def observe(self, action: str, obs) -> None:
        super().observe(action, obs)
        self.frames.append([image_data_url(c.rgb) for c in obs.cameras])
        self.obs = obs

    def _common(self) -> dict:
        return {
            "options": options_text(),
            "typed_objects": "\n".join(f"{n}:{t}" for n, t in sorted(self.types.items())),
            "type_hierarchy": type_hierarchy(),
            "goal_str": self.goal_str,
            "action_history": "\n".join(format_action(a, self.types) for a in self.history) or "(none)",
        }

    def _message(self, text: str, images: list[str]) -> list[dict]:
        if not self.send_images or not images:
            return [{"role": "user", "content": text}]
        parts = [{"type": "text", "text": text}] + [{"type": "image_url", "image_url": {"url": u}} for u in images]
        return [{"role": "user", "content": parts}]

    def act(self) -> str | None:
        try:
            return self._act()
        except ModelError as exc:
            # A server that fails is the end of this episode, recorded, not a crash.
            self.stop_reason = f"model error: {exc.message}"
            return None

    def _act(self) -> str | None:
        raise NotImplementedError

    def _first_action(self, reply: str) -> str | None:
        plan = parse_plan(reply, self.types)
        self.replies.append({"step": len(self.history), "reply": reply[:4000], "parsed": list(plan.actions),
                             "error": plan.error})
        if plan.actions:
            return plan.actions[0]
        self.stop_reason = f"no usable plan: {plan.error or 'the plan is empty'}"
        return None


class VLMEndToEnd(_ModelPolicy):
    """Images and the action history in, an action list out."""

    name = "vlm-e2e"

    def __init__(self, vlm: ChatModel, goal_text: str, goal_pddl: str, **kw):
        super().__init__(goal_text, goal_pddl, **kw)
        self.vlm = vlm

    def _act(self) -> str | None:
        prompt = VLM_PLANNER.format(**self._common())
        images = [u for frame in self.frames[-(self.history_images + 1):] for u in frame]
        return self._first_action(self.vlm.chat(self._message(prompt, images)).text)


class CaptionLLM(_ModelPolicy):
    """A caption of every observation so far goes to an LLM that plans."""

    name = "caption-llm"

    def __init__(self, vlm: ChatModel, llm: ChatModel, goal_text: str, goal_pddl: str, **kw):
        super().__init__(goal_text, goal_pddl, **kw)
        self.vlm, self.llm = vlm, llm
        self.captions: list[str] = []

    def reset(self, obs, seed: int) -> None:
        super().reset(obs, seed)
        self.captions = [self._caption()]

    def observe(self, action: str, obs) -> None:
        super().observe(action, obs)
        self.captions.append(self._caption())

    def _caption(self) -> str:
        text = CAPTION.format(names=", ".join(sorted(self.types)))
        try:
            return self.vlm.chat(self._message(text, self.frames[-1])).text.strip()
        except ModelError as exc:
            return f"(no caption: {exc.message})"

    def _act(self) -> str | None:
        state = "\n".join(f"after step {i}: {c}" for i, c in enumerate(self.captions))
        prompt = LLM_PLANNER.format(state_str=state, **self._common())
        return self._first_action(self.llm.chat([{"role": "user", "content": prompt}]).text)


class LabelLLM(_ModelPolicy):
    """VLM-labelled predicates (no uncertainty: what is not labelled true is left out) go to an LLM that plans."""

    name = "label-llm"

    def __init__(self, vlm: ChatModel, llm: ChatModel, goal_text: str, goal_pddl: str, *, samples: int = 1, **kw):
        super().__init__(goal_text, goal_pddl, **kw)
        self.llm = llm
        self.labeller = VLMPerceiver(vlm, config=VLMConfig(samples=samples, send_images=self.send_images))

    def _act(self) -> str | None:
        domain = robot_domain()
        names = sorted(set(self.visible) | {ROBOT})
        questions = []
        for pred, info in PREDICATES.items():
            if info.kind in ("visual", "sensed"):
                pools = [[n for n in names if domain.is_subtype(self.types[n], t)] for t in domain.predicates[pred]]
                questions.extend(Atom(pred, c) for c in itertools.product(*pools))
        self.labeller.types.update(self.types)
        answers = self.labeller.evaluate(self.obs, questions)
        true = [question_text(a.atom, self.types) for a in answers if a.value]
        true += [question_text(a, self.types) for a in sorted(self.obs.facts)]
        prompt = LLM_PLANNER.format(state_str="\n".join(true) or "(nothing labelled true)", **self._common())
        return self._first_action(self.llm.chat([{"role": "user", "content": prompt}]).text)


from bklva.pddl.model import Atom  # noqa: E402  (after the prompts, which are long)


def run_policy(policy: Policy, env, *, seed: int, max_steps: int, recorder=None) -> RobotEpisode:
    """One baseline episode; ``env.goal_reached()`` is the evaluation's check, never shown to the policy."""
    start = time.perf_counter()
    if getattr(policy, "needs_oracle", False) and getattr(policy, "_channel", None) is None:
        policy.connect(env.oracle_channel())
    obs = env.reset(seed=seed)
    policy.reset(obs, seed)
    known = lambda: _Known(tuple(_Obj(n) for n in sorted(policy.types) if n != ROBOT))  # noqa: E731
    initial = {"visible": sorted(policy.visible), "objects": [{"name": n, "type": t} for n, t in sorted(policy.types.items())],
               "known_true": [], "known_false": [], "answers": []}
    if recorder:
        recorder.start(initial, obs, known())
    steps: list[StepRecord] = []

    def done(success: bool, why: str) -> RobotEpisode:
        ep = RobotEpisode(success, why, tuple(steps), (), time.perf_counter() - start, initial)
        if recorder:
            recorder.end(ep)
        return ep

    while True:
        if env.goal_reached():
            return done(True, "the task's goal holds in the world")
        if len(steps) >= max_steps:
            return done(False, f"step limit ({max_steps}) reached")
        t0 = time.perf_counter()
        action = policy.act()
        if action is None:
            return done(False, f"stuck: {policy.stop_reason}")
        seen = set(policy.types)
        obs, info = env.step(action)
        if info.legal:
            policy.observe(action, obs)
        new = tuple(sorted(set(policy.types) - seen))
        rec = StepRecord(len(steps) + 1, action, info.legal, None, str(obs.sensed) if obs.sensed else None, None,
                         tuple(sorted(policy.visible)), (), new, (), (), (), (), None, (action,), time.perf_counter() - t0)
        steps.append(rec)
        if recorder:
            recorder.step(rec, obs, known())
        if not info.legal:
            return done(False, f"illegal transition: {info.reason}")
