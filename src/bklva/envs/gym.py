"""The robot tasks as Gymnasium environments (``gymnasium.make("bklva/DrawerCleaning-v0")``).

``BklvaGymEnv`` wraps ``bklva.envs.robot.RobotEnv`` in a real ``gymnasium.Env``:

- ``observation_space`` is a ``Dict``: one entry per camera (``"body"``, ``"hand"``), each a
  ``Dict`` of ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres, ``intrinsics`` (3, 3)
  and ``pose`` (4, 4, camera to world, OpenCV axes) and - only where the perceiver is the
  oracle (``perceiver="oracle"``, the default) - ``segmentation`` (H, W) int32, indices into
  the per-camera labels that ``info["oracle"]["labels"]`` carries; plus ``"robot"``, a
  ``MultiBinary`` over ``env.robot_atoms`` (what the robot knows of itself: gripper, hand,
  reach, view, drawers it opened). With ``render=False`` there are no camera entries.
- ``action_space`` is ``Discrete(N)``, N the number of type-valid groundings of the robot
  domain's schemas over every object the task has at the chosen sizes. Index ``i`` is the
  ground PDDL action ``env.action_names[i]``, where ``action_names`` holds the ground actions
  of the *current object set* - the objects the robot has seen so far (and itself) - so
  that no index names an object before the robot has seen it. The list grows as objects are
  discovered, new actions appended (sorted among themselves), so an index keeps its action
  for the whole episode; ``info["action_names"]`` is the list; an index past it is an illegal
  no-op. ``env.action_index(text)`` maps back. ``step`` also takes the PDDL text itself
  (``"(opendrawer robot drawer1)"``), the agent's own object names included. With
  ``perceiver="model"`` the indices name only what the agent declared (``resolve``): the task
  has a fixed number of *slots* per type (``env.unwrapped.slots``: ``?cup1``, ``?cup2``, ...,
  as many as the sizes give objects of that type), each newly declared name takes the next
  free slot of its type in the order it is declared, and the ground actions over it are
  appended; ``info["slots"]`` says which name holds which slot, and the ``robot`` vector is
  over the slots (``env.robot_atoms``). A name of a type whose slots are all taken (a phantom
  beyond the task's count) gets no index. Nothing in the indices, ``info`` or the observation
  names the simulator's objects. Any other action
  is accepted or refused exactly as ``action_space.contains`` (Gymnasium's ``Discrete``)
  decides: a Python or NumPy integer, or a 0-d integer array, in range; ``None``, ``1.7``,
  ``np.array([3])`` or ``[1, 2]`` raise ``InvalidAction`` (a ``BklvaError`` and a
  ``ValueError``), never a truncation.
- ``info["action_mask"]`` (int8, N) is the **legality mask**: 1 exactly where ``step(i)`` would
  be legal now (``info["legal"]`` True) - the index names an action and its precondition holds
  in the world. It is computed from the simulator's true state, as a game's legal-move mask
  is, so it can reveal what the robot does not know (picking a cup is legal only when the cup
  is empty): use it for masked RL, not for a belief-space agent. ``info["named_mask"]`` marks
  the indices that name an action (over the objects seen so far), legal or not; it reveals
  nothing hidden.
- ``reward`` is 1.0 on the step that reaches the goal; ``terminated`` is True when the goal
  holds in the world (Gymnasium's terminal state); ``truncated`` comes from the ``TimeLimit``
  wrapper that registration adds (``max_episode_steps``, default 200, the CLI's step limit).
  An illegal action changes nothing: ``info["legal"]`` is False and ``info["reason"]`` says why.
- ``info["oracle"]`` is the oracle channel, only with ``perceiver="oracle"``: the true value
  of what the views show, the segmentation labels and the visible objects (type,
  description, by the simulator's names; ``info["objects"]`` too); only the oracle perceiver
  reads it, and the observation never carries it. With ``perceiver="model"`` neither is there
  (nor the segmentation): a model's agent names what it finds and declares its names with
  ``env.unwrapped.resolve(referents)``, which returns the robot's self-knowledge over them.
  ``info["sensed"]`` is the atom the step's sensing action looked at, ``info["shows_contents"]``
  whether the views show what containers hold.

Sizes and noise are ``make`` keyword arguments: ``gymnasium.make("bklva/SortWeight-v0",
boxes=3, noise_wrong=0.1)``. The noise is the oracle perceiver's (``env.perceiver()``), not
the world's. ``GymEnvironment`` adapts any such env (wrappers included) back to bklva's
``Environment`` protocol, so ``RobotAgent`` runs on ``gymnasium.make``'s env
(``bklva.app.gym.run_agent``).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from bklva.envs import _register
from bklva.envs._ids import MAX_EPISODE_STEPS, TASK_IDS  # noqa: F401  (MAX_EPISODE_STEPS re-exported)
from bklva.envs.render import FAR
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.errors import BklvaError, did_you_mean
from bklva.observation import CameraFrame, Masks, Observation, OracleChannel, OracleView, Referent, StepInfo
from bklva.pddl.model import Atom
from bklva.perception.oracle import NoiseModel, OraclePerceiver
from bklva.tasks import make_world, robot_domain, task_spec
from bklva.tasks.predicates import PREDICATES
from bklva.tasks.world import ROBOT

CAMERAS = ("body", "hand")
PERCEIVERS = ("oracle", "model")
# Segmentation indices: labels[0] is the background; a scene never shows this many bodies.
_MAX_LABELS = 4096
_FAR = float(FAR) + 1.0  # the renderer's far plane (with room for float32 rounding)
_BOUND = 1e6  # intrinsics (pixels) and poses (metres) stay far inside it


def register_envs() -> None:
    """Register the four tasks with Gymnasium (idempotent; importing ``bklva.envs`` already did)."""
    _register()


def ground_action_names(types: Mapping[str, str]) -> tuple[str, ...]:
    """Every type-valid grounding of every robot-domain schema over ``types`` (name -> type), sorted."""
    domain = robot_domain()
    out = []
    for schema in domain.actions:
        pools = [sorted(n for n, t in types.items() if domain.is_subtype(t, pt)) for _, pt in schema.params]
        for combo in itertools.product(*pools):
            out.append("(" + " ".join((schema.name, *combo)) + ")")
    return tuple(sorted(out))


def robot_atom_table(types: Mapping[str, str]) -> tuple[Atom, ...]:
    """The robot's self-knowledge atoms (predicates of kind ``robot``) over ``types``, sorted."""
    domain = robot_domain()
    out = []
    for name, info in PREDICATES.items():
        if info.kind != "robot":
            continue
        pools = [sorted(n for n, t in types.items() if domain.is_subtype(t, pt)) for pt in domain.predicates[name]]
        out.extend(Atom(name, combo) for combo in itertools.product(*pools))
    return tuple(sorted(out))


def _slot_names(types: Mapping[str, str]) -> dict[str, str]:
    """One slot per object of the task, by type only (``?cup1``, ``?cup2``, ``?surface1``): how many of
    each type the task's sizes give, which is public, never the world's own names."""
    out: dict[str, str] = {}
    for typ in sorted({t for n, t in types.items() if n != ROBOT}):
        k = sum(1 for n, t in types.items() if t == typ and n != ROBOT)
        out.update({f"?{typ}{i}": typ for i in range(1, k + 1)})
    return out


class InvalidAction(BklvaError, ValueError):
    """``step`` was given something that is not an element of ``action_space`` (nor PDDL text)."""


class BklvaGymEnv(gymnasium.Env):
    """One bklva robot task as a ``gymnasium.Env`` (see the module docstring for the spaces)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, task: str, render_mode: str | None = None, *, width: int = 320, height: int = 240,
                 render: bool = True, perceiver: str = "oracle", noise_wrong: float = 0.0,
                 noise_abstain: float = 0.0, **sizes: int):
        spec = task_spec(task)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise BklvaError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
        if perceiver not in PERCEIVERS:
            raise BklvaError(f"perceiver {perceiver!r} is not one of {', '.join(PERCEIVERS)}")
        unknown = [k for k in sizes if k not in spec.params]
        if unknown:
            raise BklvaError(f"bklva/{task}: unknown keyword {unknown[0]!r}{did_you_mean(unknown[0], spec.params)}; "
                             f"sizes: {', '.join(spec.params)}; options: width, height, render, perceiver, "
                             f"noise_wrong, noise_abstain, render_mode")
        for key, value in sizes.items():
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                lo, hi = spec.limits[key]
                raise BklvaError(f"bklva/{task}: size {key}={value!r} must be an integer from {lo} to {hi}")
        sizes = {k: int(v) for k, v in sizes.items()}
        for name, p in (("noise_wrong", noise_wrong), ("noise_abstain", noise_abstain)):
            if not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
                raise BklvaError(f"{name} must be a probability in [0, 1], got {p!r}")
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, int) or not 16 <= v <= 4096:
                raise BklvaError(f"{name} must be an integer from 16 to 4096, got {v!r}")
        if render_mode == "rgb_array" and not render:
            raise BklvaError("render_mode='rgb_array' needs render=True (there are no images to return)")
        self.task = task
        self.render_mode = render_mode
        self.perceiver_kind = perceiver
        self.noise = (float(noise_wrong), float(noise_abstain))
        self._render = bool(render)
        self.robot_env = RobotEnv(task, dict(sizes), EnvConfig(width=width, height=height, render=render,
                                                               agent_names=perceiver == "model",
                                                               sharper=False))  # the observation space's shape is fixed
        # The object set depends on the sizes only (never on the seed), so the spaces are fixed.
        types = make_world(task, 0, dict(sizes)).types
        self._types = dict(types)
        self._max_actions = len(ground_action_names(types))
        self.action_names: tuple[str, ...] = ()  # the current object set's, filled by reset()
        self._index: dict[str, int] = {}
        self._known: set[str] = set()
        # With a model perceiver the indices name only the agent's declared objects: each declared
        # name takes the next free slot of its type (as many slots of a type as the task's sizes give
        # objects of it), and the robot vector is over the slots (``SLOT`` names), never the world's.
        self._model = perceiver == "model"
        self._slots = _slot_names(types) if self._model else {}
        self._bound: dict[str, str] = {}  # agent name -> its slot
        self.robot_atoms = robot_atom_table({ROBOT: "robot", **self._slots} if self._model else types)
        self._robot_index = {a: i for i, a in enumerate(self.robot_atoms)}
        self.action_space = spaces.Discrete(self._max_actions)
        entries: dict[str, spaces.Space] = {}
        if render:
            for cam in CAMERAS:
                view = {
                    "rgb": spaces.Box(0, 255, (height, width, 3), np.uint8),
                    "depth": spaces.Box(0.0, _FAR, (height, width), np.float32),
                    "intrinsics": spaces.Box(-_BOUND, _BOUND, (3, 3), np.float64),
                    "pose": spaces.Box(-_BOUND, _BOUND, (4, 4), np.float64),
                }
                if perceiver == "oracle":
                    view["segmentation"] = spaces.Box(0, _MAX_LABELS, (height, width), np.int32)
                entries[cam] = spaces.Dict(view)
        entries["robot"] = spaces.MultiBinary(len(self.robot_atoms))
        self.observation_space = spaces.Dict(entries)
        self._last: Observation | None = None

    # -- the mapping between indices and PDDL ---------------------------------------------

    def action_index(self, action: str) -> int:
        """The index of a ground PDDL action (``"(opendrawer robot drawer1)"``)."""
        key = "(" + " ".join(action.strip().strip("()").lower().split()) + ")"
        if key not in self._index:
            raise BklvaError(f"{action!r} is not a ground action over the objects seen so far in {self.task}")
        return self._index[key]

    def action_name(self, index: int) -> str:
        return self.action_names[int(index)]

    # -- Gymnasium API ---------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        world_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        obs = self.robot_env.reset(seed=world_seed)
        self._last = obs
        self.action_names, self._index, self._known, self._bound = (), {}, set(), {}
        self._discover(obs)
        return self._encode(obs), self._info(obs, None, StepInfo(True), world_seed)

    def step(self, action):
        if self._last is None:
            raise BklvaError("step() before reset()")
        if isinstance(action, str):
            text = action
        else:
            idx = self._index_of(action)
            if idx >= len(self.action_names):
                obs = self._last
                why = (f"index {idx} names no action yet: the {len(self.action_names)} actions over the objects "
                       f"seen so far are indices 0..{len(self.action_names) - 1}")
                return self._encode(obs), 0.0, bool(self.robot_env.goal_reached()), False, self._info(
                    obs, None, StepInfo(False, why), None)
            text = self.action_names[idx]
        obs, step = self.robot_env.step(text)
        self._last = obs
        self._discover(obs)
        terminated = bool(self.robot_env.goal_reached())
        reward = 1.0 if terminated and step.legal else 0.0
        return self._encode(obs), reward, terminated, False, self._info(obs, text, step, None)

    def _index_of(self, action) -> int:
        """``action`` as an index, accepted exactly when ``action_space.contains`` accepts it."""
        n = self._max_actions
        if self.action_space.contains(action):
            return int(action)
        if isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_)):
            raise InvalidAction(f"action index {action} outside 0..{n - 1} (action_space is Discrete({n}))")
        shown = repr(action)
        shown = shown if len(shown) <= 80 else shown[:80] + "..."
        kind = type(action).__name__ + (f" of shape {action.shape} and dtype {action.dtype}"
                                        if isinstance(action, np.ndarray) else "")
        raise InvalidAction(f"action {shown} ({kind}) is not in Discrete({n}): give one integer from 0 to "
                            f"{n - 1} (a Python int, a NumPy integer or a 0-d integer array) or a ground "
                            f"action's PDDL text")

    def render(self):
        if self.render_mode != "rgb_array" or self._last is None or not self._last.cameras:
            return None
        return self._last.cameras[0].rgb.copy()

    def close(self):
        self.robot_env.close()

    # -- the noise of the oracle perceiver -----------------------------------------------

    def perceiver(self, seed: int = 0):
        """The oracle perceiver with this env's noise (``noise_wrong``, ``noise_abstain``)."""
        return OraclePerceiver(NoiseModel(self.noise[0], self.noise[1], seed))

    def resolve(self, referents: Mapping[str, Referent]) -> frozenset[Atom]:
        """Declare the agent's own names by their positions; the robot's self-knowledge over them.
        With a model perceiver, each newly declared name takes the next free slot of its type, in the
        order given, and the ground actions over it join ``action_names`` (a name of a type whose
        slots are all taken gets no index: step it by its PDDL text)."""
        facts = self.robot_env.resolve(referents)
        if self._model:
            for name, r in referents.items():
                typ = r.type if isinstance(r, Referent) else r[0]
                if name in self._bound or name == ROBOT:
                    continue
                free = [sl for sl, t in self._slots.items() if t == typ and sl not in self._bound.values()]
                if free:
                    self._bound[name] = free[0]
            self._grow({ROBOT: "robot", **{n: self._slots[sl] for n, sl in self._bound.items()}})
        return facts

    @property
    def slots(self) -> dict[str, str | None]:
        """With a model perceiver: each slot (``?cup1``, ...) and the agent's name bound to it (None: free)."""
        back = {sl: n for n, sl in self._bound.items()}
        return {sl: back.get(sl) for sl in self._slots}

    # -- internals -----------------------------------------------------------------------

    def _discover(self, obs: Observation) -> None:
        """Append the ground actions over newly seen objects (world names only) to ``action_names``;
        with a model perceiver, nothing: its indices grow as the agent declares names (``resolve``)."""
        if self._model:
            return
        view = self.robot_env.oracle_channel().view
        objects = view.objects if view is not None else {}
        seen = {ROBOT, *objects, *(a for atom in obs.facts for a in atom.args)}
        new = {n for n in seen if n in self._types} - self._known
        if not new:
            return
        self._known |= new
        self._grow({n: self._types[n] for n in self._known})

    def _grow(self, types: Mapping[str, str]) -> None:
        """Append the ground actions over ``types`` not listed yet (sorted among themselves): an index
        keeps its action for the episode. At most as many as ``action_space`` holds: ``types`` has no
        more objects of a type than the task does."""
        fresh = [a for a in ground_action_names(types) if a not in self._index]
        self.action_names = self.action_names + tuple(fresh)
        self._index.update({a: i for i, a in enumerate(self.action_names)})

    def _encode(self, obs: Observation) -> dict:
        out: dict[str, Any] = {}
        if self._render:
            for cam in obs.cameras:
                # Fresh arrays on every call (Gymnasium: users keep what they are given).
                view = {"rgb": np.array(cam.rgb, dtype=np.uint8), "depth": np.array(cam.depth, dtype=np.float32),
                        "intrinsics": np.array(cam.intrinsics, dtype=np.float64),
                        "pose": np.array(cam.pose, dtype=np.float64)}
                out[cam.name] = view
            if self.perceiver_kind == "oracle":
                for m in self.robot_env.oracle_channel().view.masks:
                    out[m.camera]["segmentation"] = np.array(m.segmentation, dtype=np.int32)
        robot = np.zeros(len(self.robot_atoms), dtype=np.int8)
        for atom in obs.facts:
            if self._model:  # the agent's names to their slots (a name with no slot has no entry)
                atom = Atom(atom.pred, tuple(a if a == ROBOT else self._bound.get(a, "") for a in atom.args))
            i = self._robot_index.get(atom)
            if i is not None:
                robot[i] = 1
        out["robot"] = robot
        return out

    def _named_mask(self) -> np.ndarray:
        mask = np.zeros(self._max_actions, dtype=np.int8)
        mask[:len(self.action_names)] = 1
        return mask

    def _legal_mask(self) -> np.ndarray:
        """1 where stepping the index now would be legal (the simulator's true state decides)."""
        mask = np.zeros(self._max_actions, dtype=np.int8)
        legal = self.robot_env.legal
        for i, name in enumerate(self.action_names):
            mask[i] = legal(name)
        return mask

    def _info(self, obs: Observation, action: str | None, step: StepInfo, seed: int | None) -> dict:
        info: dict[str, Any] = {
            "action": action,
            "legal": step.legal,
            "reason": step.reason,
            "note": step.note,  # what the environment says of a legal step (StepInfo.note)
            "action_names": self.action_names,
            "action_mask": self._legal_mask(),  # legality (true state); see the module docstring
            "named_mask": self._named_mask(),
            "facts": obs.facts,  # the robot's self-knowledge, also over the agent's own names
            "sensed": obs.sensed,
            "shows_contents": obs.shows_contents,
        }
        if self.perceiver_kind == "oracle":
            view = self.robot_env.oracle_channel().view
            info["objects"] = dict(view.objects)
            info["oracle"] = {
                "ground_truth": dict(view.ground_truth),  # Mapping[Atom, bool]; str(atom) is its PDDL text
                "sensed": obs.sensed,
                "labels": {m.camera: m.labels for m in view.masks},
                "shows_contents": obs.shows_contents,
                "objects": dict(view.objects),
            }
        if self._model:
            info["slots"] = self.slots
        if seed is not None:
            info["seed"] = seed
        return info


class GymEnvironment:
    """bklva's ``Environment`` protocol over a Gymnasium env made from ``BklvaGymEnv`` (wrappers allowed).

    The observation the agent gets is rebuilt from the Gymnasium observation (images, depth,
    the robot vector) and ``info`` (the sensed atom). With ``perceiver="oracle"`` the oracle
    channel (``oracle_channel()``) is rebuilt from the segmentation and ``info["oracle"]``; only
    the oracle perceiver reads it. ``resolve`` declares the agent's own names.
    """

    def __init__(self, env: gymnasium.Env):
        if not isinstance(env.unwrapped, BklvaGymEnv):
            raise BklvaError(f"GymEnvironment needs a bklva environment, got {type(env.unwrapped).__name__}")
        self.env = env
        self.truncated = False
        self.terminated = False
        self._oracle = OracleChannel()
        self._masks: tuple[Masks, ...] = ()
        self._objects: dict[str, tuple[str, str]] = {}

    def reset(self, *, seed: int | None = None) -> Observation:
        obs, info = self.env.reset(seed=seed)
        self.truncated = self.terminated = False
        return self._decode(obs, info)

    def step(self, action: str) -> tuple[Observation, StepInfo]:
        obs, _reward, terminated, truncated, info = self.env.step(action)
        self.terminated, self.truncated = bool(terminated), bool(truncated)
        return self._decode(obs, info), StepInfo(bool(info["legal"]), info["reason"], info.get("note", ""))

    def resolve(self, referents: Mapping[str, Referent]) -> frozenset[Atom]:
        base = self.env.unwrapped
        facts = base.resolve(referents)
        if self._oracle.view is not None:
            # The truth of this observation, now read through the names just declared.
            truth = dict(base.robot_env.oracle_channel().view.ground_truth)
            self._oracle.update(OracleView(self._masks, truth, self._objects))
        return facts

    def oracle_channel(self) -> OracleChannel:
        return self._oracle

    def goal_reached(self) -> bool:
        return self.env.unwrapped.robot_env.goal_reached()

    def close(self) -> None:
        self.env.close()

    def _decode(self, obs: dict, info: dict) -> Observation:
        oracle = info.get("oracle")
        cameras, masks = [], []
        for cam in CAMERAS:
            view = obs.get(cam)
            if view is None:
                continue
            cameras.append(CameraFrame(cam, view["rgb"], view["depth"], view["intrinsics"], view["pose"]))
            if oracle is not None:
                seg = view.get("segmentation")
                if seg is None:
                    seg = np.zeros(view["depth"].shape, dtype=np.int32)
                masks.append(Masks(cam, seg, tuple(oracle["labels"].get(cam, ("",)))))
        if oracle is not None:
            self._masks, self._objects = tuple(masks), dict(oracle["objects"])
            self._oracle.update(OracleView(self._masks, dict(oracle["ground_truth"]), self._objects))
        return Observation(tuple(cameras), frozenset(info["facts"]), info["sensed"],
                           shows_contents=bool(info["shows_contents"]))


def make(env_id: str, **kwargs) -> gymnasium.Env:
    """``gymnasium.make`` for a bklva id, with the registration done and bad ids named."""
    register_envs()
    if env_id not in TASK_IDS:
        raise BklvaError(f"unknown environment {env_id!r}{did_you_mean(env_id, TASK_IDS)}; known: {', '.join(TASK_IDS)}")
    return gymnasium.make(env_id, **kwargs)

