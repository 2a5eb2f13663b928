"""The ``Environment`` interface over a RISE dataset: the agent steps through the graph."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from PIL import Image

from bklva.envs.names import NameBinding, Place, named_truth
from bklva.envs.rise.dataset import INDEX, RiseDataset, RiseState, RiseView, load_rise, parse_atom
from bklva.envs.rise.graph import Graph, observed_atom  # noqa: F401  (observed_atom re-exported)
from bklva.envs.robot import _look, build_observation
from bklva.errors import BklvaError
from bklva.observation import (CameraFrame, Masks, Observation, OracleChannel, OracleView, Referent, StepInfo,
                               shown_labels)
from bklva.pddl.model import Atom
from bklva.tasks import robot_domain
from bklva.tasks.predicates import LOOK_SCHEMAS, POSITION_LOOK, PREDICATES
from bklva.tasks.world import ROBOT, sensable_atoms


class RiseEnv:
    """The ``Environment`` interface over a RISE dataset.

    ``step(action)`` follows the current state's transition for that action. A state
    without views gives an observation with no cameras; a view without depth gives zeros.
    An observation shows the state's views but those marked ``extra`` (other viewpoints of the
    same state); a look at a position shows one view, the best unshown one for that position.
    The views' segmentation (the background label alone where a view has none) goes to the
    oracle channel (``oracle_channel()``), with the truth of what the views show.
    """

    def __init__(self, folder: str | Path | RiseDataset, *, agent_names: bool = False):
        self.agent_names = agent_names  # as ``EnvConfig.agent_names``: only the agent's declared names come back
        self.dataset = folder if isinstance(folder, RiseDataset) else load_rise(folder)
        ds = self.dataset
        self._graph = None
        self._types = ds.types
        self._descriptions = {o.name: o.description for o in ds.objects}
        self._edges = {sid: {(t.operator, t.args): t for t in s.transitions} for sid, s in ds.states.items()}
        self._frames: dict[str, tuple[tuple[CameraFrame, Masks], ...]] = {}
        self._shown = _sensable(self._types) if ds.fully_observable else frozenset()
        self._state: str | None = None
        self._seen: set[str] = set()
        # The agent's own names, resolved by position against where the views show each object
        # (segmentation and depth back-projected); an object out of view keeps its last place.
        self._names = NameBinding(robot_domain().is_subtype)
        self._places: dict[str, Place] = {}
        self._oracle = OracleChannel()
        self._truth: dict[Atom, bool] = {}
        self._masks: tuple[Masks, ...] = ()
        self._objects: dict[str, tuple[str, str]] = {}
        self._views_shown: dict[str, set[int]] = {}  # per state, the views this episode has shown of it

    # -- interface -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> Observation:
        """Back to the initial state; ``seed`` is accepted for the interface (a dataset is one world)."""
        self._state = self.dataset.initial
        self._seen = set()
        self._names.clear(self.agent_names)
        self._places = {}
        self._views_shown = {}
        return self._observe(None)

    def step(self, action: str) -> tuple[Observation, StepInfo]:
        if self._state is None:
            raise BklvaError("step() before reset()")
        here = self._state
        if action.strip().strip("()").split()[:1] == [POSITION_LOOK]:
            return self._position_look(action)
        named, back, why = self._names.action(action)
        if named is None:
            return self._observe(None), StepInfo(False, why)
        # Reasons quote the action as the agent said it: its names, never the dataset's.
        said, action = action, named
        try:
            call = parse_atom(action)
        except BklvaError as e:
            return self._observe(None), StepInfo(False, f"{said}: not an action call ({e.message})")
        if call.pred in LOOK_SCHEMAS:
            look = _look(action, self._types)
            if look is not None:
                # A look at a visual fact stays in the state: its views are shown, and asked, again.
                # A dataset holds one set of images per state, so a second look is a fresh answer
                # of the perceiver about the same images (fresh noise for the oracle, a fresh
                # sample for a model), not a new viewpoint.
                return self._observe(look, back), StepInfo(True)
        t = self._edges[here].get((call.pred, call.args))
        if t is None:
            return self._observe(None), StepInfo(False, f"the dataset has no transition for {said} from state {here!r}")
        self._state = t.to
        if not t.success:
            why = t.reason or "the dataset marks it as failing"
            return self._observe(None), StepInfo(False, f"{said}: {why} (state {here!r})")
        return self._observe(observed_atom(call), back), StepInfo(True)

    def close(self) -> None:
        self._frames.clear()

    # -- for evaluation only (the agent never calls these) ---------------------------------

    @property
    def current_state(self) -> str | None:
        return self._state

    @property
    def hidden_state(self) -> frozenset[Atom]:
        if self._state is None:
            raise BklvaError("hidden_state before reset()")
        return self.dataset.states[self._state].atoms

    def goal_reached(self) -> bool:
        """The dataset's goal is true in the current state."""
        if self._state is None:
            raise BklvaError("goal_reached before reset()")
        if self._graph is None:
            self._graph = Graph(self.dataset)
        return self._graph.holds(self._state)

    # -- internals ---------------------------------------------------------------------

    def resolve(self, referents: Mapping[str, Referent]) -> frozenset[Atom]:
        """Bind the agent's names to the dataset's objects by the positions it holds; the robot's
        self-knowledge over them."""
        if self._state is None:
            raise BklvaError("resolve() before reset()")
        state = self.dataset.states[self._state]
        held = state.held[0] if state.held else None
        supports = {a.args[0]: a.args[1] for a in state.atoms if a.pred in ("on", "inside")}
        self._names.declare({n: r if isinstance(r, Referent) else Referent(*r) for n, r in referents.items()},
                            self._places, self._types, held, supports)
        self._publish()
        mine = frozenset(a for a in state.atoms if PREDICATES.get(a.pred) and PREDICATES[a.pred].kind == "robot")
        return self._names.facts(mine)

    def oracle_channel(self) -> OracleChannel:
        """The dataset's segmentation and truth of each observation, for the oracle perceiver only."""
        return self._oracle

    def resolve_name(self, name: str) -> str | None:
        """The dataset object an agent name refers to now (evaluation only), None for a phantom."""
        return self._names.to_world(name)

    def _locate(self, views) -> None:
        """Where each object the views segment stands: its mask's points in the world frame."""
        for cam, masks in views:
            if len(masks.labels) < 2 or not np.any(cam.depth > 0):
                continue
            k = cam.intrinsics
            for i, name in enumerate(masks.labels):
                if not name or name not in self._types:
                    continue
                rows, cols = np.nonzero((masks.segmentation == i) & (cam.depth > 0))
                if rows.size < 12:
                    continue
                z = cam.depth[rows, cols]
                pts = np.stack([(cols - k[0, 2]) * z / k[0, 0], (rows - k[1, 2]) * z / k[1, 1], z, np.ones_like(z)])
                world = (cam.pose @ pts)[:3]
                lo, hi = np.percentile(world, 5, axis=1), np.percentile(world, 95, axis=1)
                self._places[name] = Place(name, self._types[name], tuple(float(v) for v in (lo + hi) / 2),
                                           tuple(float(v) for v in (hi - lo) / 2))

    def _position_look(self, action: str) -> tuple[Observation, StepInfo]:
        """``(lookatposition robot NAME)``: of the state's views, the one this episode has not yet shown
        whose camera sees the position the agent declared for NAME best (nearest the image's
        centre, in front of the camera; views without a pose or intrinsics in their order), so
        that the look brings images the agent has not had; where every view has been shown (or
        the state holds one), the best of them again, and the step's note says so."""
        parts = action.strip().strip("()").split()
        if len(parts) != 3 or parts[1] != ROBOT:
            return self._observe(None), StepInfo(False, f"{action}: wrong arguments for {POSITION_LOOK}")
        name = parts[2]
        ref = self._names.referents.get(name) if self._names.active else None
        if ref is None and (self._names.active or name not in self._types):
            return self._observe(None), StepInfo(False, f"{action}: {name} is not an object the agent has declared")
        if ref is not None:
            point = ref.position
        else:  # the dataset's own names (its segmentation): where its views place the object
            place = self._places.get(name)
            point = None if place is None else place.centre
        state = self.dataset.states[self._state]
        views = self._cameras(state)
        if not views:
            return self._observe(None), StepInfo(True, note=f"state {state.id!r} holds no views: no images to look at")
        unused = [i for i in range(len(views)) if i not in self._views_shown.get(state.id, ())]
        pick = _best_view(views, unused or range(len(views)), point)
        if len(views) == 1:
            note = (f"state {state.id!r} holds one view: the look shows the same images again "
                    f"(no new evidence)")
        elif not unused:
            note = (f"all {len(views)} views of state {state.id!r} have been shown: the look shows "
                    f"{views[pick][0].name!r} again (no new evidence)")
        else:
            note = f"view {views[pick][0].name!r}, one of the {len(views)} of state {state.id!r} not shown before"
        return self._observe(None, None, (pick,)), StepInfo(True, note=note)

    def _observe(self, sensed: Atom | None, back: dict[str, str] | None = None,
                 which: tuple[int, ...] | None = None) -> Observation:
        """The state's observation: its ordinary views (those not ``extra``), or the views ``which``."""
        state = self.dataset.states[self._state]
        visible = set(state.visible) | set(state.held)  # what the gripper holds is in view
        self._seen |= visible
        every = self._cameras(state)
        if which is None:
            which = tuple(i for i, v in enumerate(state.views) if not v.extra)
        self._views_shown.setdefault(state.id, set()).update(which)
        views = tuple(every[i] for i in which)
        self._locate(views)
        obs, oracle = build_observation(self._types, self._descriptions, state.atoms, visible, self._seen,
                                        tuple(f for f, _ in views), sensed, self._shown, tuple(m for _, m in views))
        self._truth, self._masks, self._objects = dict(oracle.ground_truth), oracle.masks, dict(oracle.objects)
        self._publish()
        return self._names.observation(obs, back)

    def _publish(self) -> None:
        self._oracle.update(OracleView(self._masks, named_truth(self._truth, self._names), self._objects))

    def _cameras(self, state: RiseState) -> tuple[tuple[CameraFrame, Masks], ...]:
        if state.id not in self._frames:
            self._frames[state.id] = tuple(self._frame(state.id, v) for v in state.views)
        return self._frames[state.id]

    def _frame(self, sid: str, view: RiseView) -> tuple[CameraFrame, Masks]:
        folder = self.dataset.folder
        where = f"state {sid!r} view {view.camera!r}"
        with Image.open(folder / view.rgb) as im:
            rgb = np.asarray(im.convert("RGB"), dtype=np.uint8)
        h, w = rgb.shape[:2]
        depth = np.zeros((h, w), np.float32) if view.depth is None else _load_npy(folder, view.depth, where)
        seg = np.zeros((h, w), np.int32) if view.segmentation is None else _load_npy(folder, view.segmentation, where)
        labels = view.labels if view.segmentation is not None else ("",)
        for name, arr in (("depth", depth), ("segmentation", seg)):
            if arr.shape != (h, w):
                raise BklvaError(f"{where}: {name} is {arr.shape[1]}x{arr.shape[0]} but the image is {w}x{h}",
                                 path=str(folder / INDEX))
        if seg.size and (seg.min() < 0 or seg.max() >= len(labels)):
            raise BklvaError(f"{where}: segmentation indices run to {int(seg.max())} but there are {len(labels)} labels",
                             path=str(folder / INDEX))
        intr = np.eye(3) if view.intrinsics is None else np.array(view.intrinsics, dtype=float)
        pose = np.eye(4) if view.pose is None else np.array(view.pose, dtype=float)
        seg = seg.astype(np.int32)
        # A label names only what its view shows (older exports listed a full cup's content everywhere).
        return (CameraFrame(view.camera, rgb, depth.astype(np.float32), intr, pose),
                Masks(view.camera, seg, shown_labels(seg, tuple(labels))))


def _best_view(views, pool, point) -> int:
    """Of the views ``pool`` (indices), the one whose camera sees ``point`` nearest its image's centre;
    the first of ``pool`` where none has a pose and intrinsics that show it (or there is no point)."""
    pool = list(pool)
    best = None
    for i in pool if point is not None else ():
        cam = views[i][0]
        h, w = cam.rgb.shape[:2]
        p = np.linalg.inv(cam.pose) @ np.array([*point, 1.0])
        if p[2] <= 1e-6 or not np.any(cam.intrinsics != np.eye(3)):
            continue  # behind the camera, or a photograph with no camera model
        u = cam.intrinsics[0, 0] * p[0] / p[2] + cam.intrinsics[0, 2]
        v = cam.intrinsics[1, 1] * p[1] / p[2] + cam.intrinsics[1, 2]
        if not (0 <= u < w and 0 <= v < h):
            continue
        off = math.hypot(u / w - 0.5, v / h - 0.5)
        if best is None or off < best[0]:
            best = (off, i)
    return pool[0] if best is None else best[1]


def _load_npy(folder: Path, rel: str, where: str) -> np.ndarray:
    try:
        return np.load(folder / rel, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise BklvaError(f"{where}: {rel} is not a NumPy array file: {e}", path=str(folder / INDEX)) from e


def _sensable(types: dict[str, str]) -> frozenset[Atom]:
    """Every atom some sensing schema can reveal over these objects (shown outright when fully observable)."""
    return sensable_atoms(types)

