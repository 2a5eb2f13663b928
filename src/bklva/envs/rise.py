"""RISE: a real-image interactive symbolic environment, stored as a folder.

A RISE dataset is a transition graph over annotated states (the paper's appendix,
"Simulated Environment Setup"): each state has its camera images, the objects in
view and in the gripper, and its true atoms; each transition is labelled with an
operator, its arguments and whether it succeeds. Users fill a folder with their
own photographs; ``export_rise`` writes one from a generated task.

Layout::

    <folder>/rise.json                       the index (format below)
    <folder>/states/<id>/<camera>.png        RGB image of one view
    <folder>/states/<id>/<camera>.depth.npy  optional: float32 depth, metres
    <folder>/states/<id>/<camera>.seg.npy    optional: int32 indices into the view's labels

Every path in ``rise.json`` is relative to the folder and must stay inside it.
Names are case-insensitive (as in PDDL) and read in lower case. The robot,
``robot``, is implicit: it is not listed among the objects.
"""

from __future__ import annotations

import json
import shutil
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from types import MappingProxyType
from typing import Any

import numpy as np

from bklva.envs.base import CameraFrame, Observation, StepInfo
from bklva.envs.robot import EnvConfig, build_observation, next_view, world_task
from bklva.envs.scene import Viewpoint
from bklva.errors import BklvaError, did_you_mean
from bklva.pddl.ground import _Grounder, applicable, apply, holds
from bklva.pddl.model import Atom, ContingentTask, Formula, Problem
from bklva.tasks import make_world, robot_domain
from bklva.tasks.world import ROBOT, scene_state, sensable_atoms

FORMAT = "rise"
VERSION = 1
INDEX = "rise.json"
MAX_REPORTED = 10  # problems quoted in load_rise's error; validate_rise returns them all
FAILED = "its precondition does not hold in this state"


# --------------------------------------------------------------------------- the dataset


@dataclass(frozen=True)
class RiseObject:
    name: str
    type: str  # a type of the robot domain
    description: str = ""


@dataclass(frozen=True)
class RiseView:
    """One camera image of a state; depth and segmentation are absent for plain photographs."""

    camera: str
    rgb: str  # relative to the dataset folder
    depth: str | None = None
    segmentation: str | None = None
    labels: tuple[str, ...] = ("",)
    intrinsics: tuple[tuple[float, ...], ...] | None = None  # 3x3
    pose: tuple[tuple[float, ...], ...] | None = None  # 4x4 camera-to-world, OpenCV convention


@dataclass(frozen=True)
class RiseTransition:
    operator: str
    args: tuple[str, ...]
    success: bool
    to: str
    reason: str = ""  # why a failing transition fails

    @property
    def action(self) -> str:
        return "(" + " ".join((self.operator, *self.args)) + ")"


@dataclass(frozen=True)
class RiseState:
    id: str
    views: tuple[RiseView, ...]
    visible: tuple[str, ...]
    held: tuple[str, ...]
    atoms: frozenset[Atom]
    transitions: tuple[RiseTransition, ...]
    viewpoint: Viewpoint | None = None  # informational: where the robot looked


@dataclass(frozen=True, eq=False)
class RiseDataset:
    folder: Path
    task: str
    goal_pddl: str
    goal_text: str
    fully_observable: bool
    objects: tuple[RiseObject, ...]
    initial: str
    states: Mapping[str, RiseState]  # read-only, in file order
    seed: int | None = None
    sizes: Mapping[str, int] = field(default_factory=dict)

    @property
    def types(self) -> dict[str, str]:
        out = {o.name: o.type for o in self.objects}
        out[ROBOT] = "robot"
        return out

    def goal(self) -> Formula | None:
        """The goal, lifted, over the dataset's objects (None when the dataset gives none)."""
        if not self.goal_pddl.strip():
            return None
        from bklva.pddl.reader import parse_formula

        return parse_formula(self.goal_pddl, robot_domain(), self.types, f"{self.folder / INDEX}: goal_pddl")


def parse_atom(text: str) -> Atom:
    """``"(on cup1 table1)"`` -> ``Atom("on", ("cup1", "table1"))``; also reads action calls."""
    s = text.strip() if isinstance(text, str) else ""
    parts = s[1:-1].split() if s.startswith("(") and s.endswith(")") else []
    if not parts or any("(" in p or ")" in p for p in parts):
        raise BklvaError(f"{text!r} is not an atom: expected '(predicate arg ...)' without nesting")
    return Atom(parts[0].lower(), tuple(p.lower() for p in parts[1:]))


# --------------------------------------------------------------------------- reading and validating


def validate_rise(folder: str | Path) -> list[str]:
    """Every problem found in the dataset at ``folder``; an empty list means it is valid."""
    return _Reader(Path(folder)).read()[1]


def load_rise(folder: str | Path) -> RiseDataset:
    """Read and check a dataset; raises ``BklvaError`` quoting its first problems."""
    reader = _Reader(Path(folder))
    dataset, problems = reader.read()
    if problems:
        shown = "\n".join("  " + p for p in problems[:MAX_REPORTED])
        more = f"\n  ... and {len(problems) - MAX_REPORTED} more" if len(problems) > MAX_REPORTED else ""
        noun = "problem" if len(problems) == 1 else "problems"
        raise BklvaError(f"not a valid RISE dataset ({len(problems)} {noun}):\n{shown}{more}",
                         path=str(reader.index), line=reader.json_line)
    assert dataset is not None
    return dataset


class _Reader:
    """One pass over ``rise.json`` that builds the dataset and collects every problem."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.index = folder / INDEX
        self.problems: list[str] = []
        self.json_line: int | None = None
        self.domain = robot_domain()

    def problem(self, where: str, msg: str) -> None:
        self.problems.append(f"{self.index}: {where + ': ' if where else ''}{msg}")

    def read(self) -> tuple[RiseDataset | None, list[str]]:
        if not self.folder.is_dir():
            self.problems.append(f"{self.folder}: no such folder")
            return None, self.problems
        try:
            text = self.index.read_text(encoding="utf-8")
        except FileNotFoundError:
            self.problems.append(f"{self.index}: no such file (a RISE folder holds its index in {INDEX})")
            return None, self.problems
        except (OSError, UnicodeDecodeError) as e:
            self.problems.append(f"{self.index}: cannot be read: {e}")
            return None, self.problems
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            self.json_line = e.lineno
            self.problems.append(f"{self.index}:{e.lineno}: malformed JSON: {e.msg} (column {e.colno})")
            return None, self.problems
        if not isinstance(doc, dict):
            self.problem("", f"the top level must be a JSON object, found {type(doc).__name__}")
            return None, self.problems
        dataset = self._dataset(doc)
        return (dataset if not self.problems else None), self.problems

    # -- the parts --------------------------------------------------------------------

    def _dataset(self, doc: dict) -> RiseDataset | None:
        if doc.get("format") != FORMAT:
            self.problem("", f"'format' must be {FORMAT!r}, found {doc.get('format')!r}")
        if doc.get("version") != VERSION:
            self.problem("", f"unsupported format version {doc.get('version')!r}; this bklva reads version {VERSION}")
        task = self._str(doc, "task", "", required=False)
        goal_pddl = self._str(doc, "goal_pddl", "", required=False)
        goal_text = self._str(doc, "goal_text", "", required=False)
        fully = doc.get("fully_observable", False)
        if not isinstance(fully, bool):
            self.problem("", f"'fully_observable' must be true or false, found {fully!r}")
            fully = False
        objects = self._objects(doc.get("objects"))
        types = {o.name: o.type for o in objects}
        types[ROBOT] = "robot"
        states_doc = doc.get("states")
        if not isinstance(states_doc, list) or not states_doc:
            self.problem("", "'states' must be a non-empty list of states")
            states_doc = []
        # Ids first, so that transitions may point forward.
        ids: list[str] = []
        for i, s in enumerate(states_doc):
            sid = s.get("id") if isinstance(s, dict) else None
            if not isinstance(sid, str) or not sid:
                self.problem(f"state #{i}", "needs an 'id' (a non-empty string)")
                ids.append("")
            elif sid in ids:
                self.problem(f"state {sid!r}", "duplicate state id")
                ids.append("")
            else:
                ids.append(sid)
        known = {i for i in ids if i}
        states = {}
        for sid, s in zip(ids, states_doc):
            if sid:
                state = self._state(sid, s, types, known)
                if state is not None:
                    states[sid] = state
        initial = doc.get("initial")
        if not isinstance(initial, str):
            self.problem("", f"'initial' must name a state id, found {initial!r}")
        elif initial not in known:
            self.problem("", f"unknown initial state {initial!r}{did_you_mean(initial, known)}")
        seed = doc.get("seed")
        sizes = doc.get("sizes") or {}
        if goal_pddl.strip():
            from bklva.pddl.reader import parse_formula

            try:
                parse_formula(goal_pddl, self.domain, types, "goal_pddl")
            except BklvaError as e:
                self.problem("goal_pddl", e.message)
        if self.problems:
            return None
        return RiseDataset(self.folder, task, goal_pddl, goal_text, fully, tuple(objects), initial,
                           MappingProxyType(states), seed if isinstance(seed, int) else None,
                           MappingProxyType(dict(sizes)) if isinstance(sizes, dict) else MappingProxyType({}))

    def _str(self, doc: dict, key: str, where: str, *, required: bool = True) -> str:
        v = doc.get(key)
        if v is None and not required:
            return ""
        if not isinstance(v, str):
            self.problem(where, f"{key!r} must be a string, found {v!r}")
            return ""
        return v

    def _objects(self, items: Any) -> list[RiseObject]:
        if not isinstance(items, list):
            self.problem("", "'objects' must be a list of {\"name\", \"type\", \"description\"}")
            return []
        out: list[RiseObject] = []
        names: set[str] = {ROBOT}
        for i, o in enumerate(items):
            where = f"object #{i}"
            if not isinstance(o, dict):
                self.problem(where, "must be an object with 'name', 'type' and 'description'")
                continue
            name, typ = self._str(o, "name", where), self._str(o, "type", where)
            desc = self._str(o, "description", where, required=False)
            if not name or not typ:
                continue
            name, typ = name.lower(), typ.lower()
            where = f"object {name!r}"
            if name in names:
                self.problem(where, "duplicate object name" + (" (the robot is implicit)" if name == ROBOT else ""))
                continue
            if typ not in self.domain.types or typ == "robot":
                choices = [t for t in self.domain.types if t != "robot"]
                self.problem(where, f"unknown type {typ!r}{did_you_mean(typ, choices)}; "
                                    f"types: {', '.join(sorted(choices))}")
                continue
            names.add(name)
            out.append(RiseObject(name, typ, desc))
        return out

    def _names(self, s: dict, key: str, where: str, types: dict[str, str]) -> tuple[str, ...]:
        v = s.get(key, [])
        if not isinstance(v, list) or not all(isinstance(n, str) for n in v):
            self.problem(where, f"{key!r} must be a list of object names")
            return ()
        out = []
        for n in v:
            n = n.lower()
            if n not in types or n == ROBOT:
                self.problem(where, f"unknown object {n!r} in {key!r}{did_you_mean(n, types)}")
            else:
                out.append(n)
        return tuple(out)

    def _state(self, sid: str, s: dict, types: dict[str, str], known: set[str]) -> RiseState | None:
        where = f"state {sid!r}"
        before = len(self.problems)
        views = self._views(s.get("views", []), where)
        visible = self._names(s, "visible", where, types)
        held = self._names(s, "held", where, types)
        atoms = set()
        raw = s.get("atoms", [])
        if not isinstance(raw, list):
            self.problem(where, "'atoms' must be a list of strings like \"(on cup1 table1)\"")
            raw = []
        for text in raw:
            atom = self._atom(text, where, types)
            if atom is not None:
                atoms.add(atom)
        transitions = []
        raw = s.get("transitions", [])
        if not isinstance(raw, list):
            self.problem(where, "'transitions' must be a list")
            raw = []
        seen: set[tuple] = set()
        for i, t in enumerate(raw):
            tr = self._transition(t, f"{where} transition #{i}", types, known)
            if tr is None:
                continue
            if (tr.operator, tr.args) in seen:
                self.problem(f"{where} transition #{i}", f"a second transition for {tr.action}; each action needs one")
                continue
            seen.add((tr.operator, tr.args))
            transitions.append(tr)
        viewpoint = None
        vp = s.get("viewpoint")
        if isinstance(vp, dict) and isinstance(vp.get("mode"), str):
            viewpoint = Viewpoint(vp["mode"], vp.get("target") if isinstance(vp.get("target"), str) else None)
        if len(self.problems) > before:
            return None
        return RiseState(sid, tuple(views), visible, held, frozenset(atoms), tuple(transitions), viewpoint)

    def _atom(self, text: Any, where: str, types: dict[str, str]) -> Atom | None:
        try:
            atom = parse_atom(text)
        except BklvaError as e:
            self.problem(where, f"atom {e.message}")
            return None
        preds = self.domain.predicates
        if atom.pred not in preds:
            self.problem(where, f"atom {text}: unknown predicate {atom.pred!r}{did_you_mean(atom.pred, preds)}")
            return None
        if not self._args_fit(atom.args, preds[atom.pred], f"atom {text}", where, types):
            return None
        return atom

    def _args_fit(self, args: tuple[str, ...], argtypes: Sequence[str], what: str, where: str,
                  types: dict[str, str]) -> bool:
        if len(args) != len(argtypes):
            self.problem(where, f"{what}: takes {len(argtypes)} argument(s), found {len(args)}")
            return False
        ok = True
        for a, t in zip(args, argtypes):
            if a not in types:
                self.problem(where, f"{what}: unknown object {a!r}{did_you_mean(a, types)}")
                ok = False
            elif not self.domain.is_subtype(types[a], t):
                self.problem(where, f"{what}: {a!r} is a {types[a]}, not a {t}")
                ok = False
        return ok

    def _transition(self, t: Any, where: str, types: dict[str, str], known: set[str]) -> RiseTransition | None:
        if not isinstance(t, dict):
            self.problem(where, "must be an object with 'operator', 'args', 'success' and 'to'")
            return None
        op = t.get("operator")
        args = t.get("args", [])
        if not isinstance(op, str) or not op:
            self.problem(where, f"'operator' must be an operator name, found {op!r}")
            return None
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            self.problem(where, "'args' must be a list of object names")
            return None
        op, args = op.lower(), tuple(a.lower() for a in args)
        call = "(" + " ".join((op, *args)) + ")"
        where = f"{where} {call}"
        ok = True
        names = [a.name for a in self.domain.actions]
        if op not in names:
            self.problem(where, f"unknown operator {op!r}{did_you_mean(op, names)}")
            ok = False
        else:
            schema = self.domain.action(op)
            ok = self._args_fit(args, [ty for _, ty in schema.params], call, where, types)
        success = t.get("success")
        if not isinstance(success, bool):
            self.problem(where, f"'success' must be true or false, found {success!r}")
            ok = False
        if "to" not in t:
            self.problem(where, "transition to nowhere: it has no 'to' state")
            ok = False
        elif not isinstance(t["to"], str) or t["to"] not in known:
            to = t["to"]
            hint = did_you_mean(to, known) if isinstance(to, str) else ""
            self.problem(where, f"transition to an unknown state {to!r}{hint}")
            ok = False
        reason = t.get("reason", "")
        if not isinstance(reason, str):
            self.problem(where, "'reason' must be a string")
            ok = False
        return RiseTransition(op, args, success, t["to"], reason) if ok else None

    def _views(self, items: Any, where: str) -> list[RiseView]:
        if not isinstance(items, list):
            self.problem(where, "'views' must be a list")
            return []
        out = []
        cameras: set[str] = set()
        for i, v in enumerate(items):
            if not isinstance(v, dict):
                self.problem(f"{where} view #{i}", "must be an object with 'camera' and 'rgb'")
                continue
            cam = v.get("camera")
            if not isinstance(cam, str) or not cam:
                self.problem(f"{where} view #{i}", "needs a 'camera' name")
                continue
            vw = f"{where} view {cam!r}"
            if cam in cameras:
                self.problem(vw, "duplicate camera")
                continue
            cameras.add(cam)
            rgb = self._path(v.get("rgb"), "rgb", vw, required=True)
            depth = self._path(v.get("depth"), "depth", vw)
            seg = self._path(v.get("segmentation"), "segmentation", vw)
            labels = v.get("labels", [""])
            if not isinstance(labels, list) or not labels or not all(isinstance(x, str) for x in labels):
                self.problem(vw, "'labels' must be a list of names, the first one \"\" (the background)")
                labels = [""]
            intr = self._matrix(v.get("intrinsics"), 3, "intrinsics", vw)
            pose = self._matrix(v.get("pose"), 4, "pose", vw)
            if rgb is not None:
                out.append(RiseView(cam, rgb, depth, seg, tuple(labels), intr, pose))
        return out

    def _matrix(self, m: Any, n: int, key: str, where: str):
        if m is None:
            return None
        try:
            a = np.asarray(m, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (n, n) or not np.isfinite(a).all():
            self.problem(where, f"{key!r} must be a {n}x{n} matrix of numbers")
            return None
        return tuple(tuple(float(x) for x in row) for row in a)

    def _path(self, rel: Any, key: str, where: str, *, required: bool = False) -> str | None:
        if rel is None and not required:
            return None
        if not isinstance(rel, str) or not rel:
            self.problem(where, f"{key!r} must be a path relative to the dataset folder, found {rel!r}")
            return None
        if "\\" in rel:
            self.problem(where, f"{key} path {rel!r}: use '/' as the separator")
            return None
        pp = PurePosixPath(rel)
        if pp.is_absolute() or PureWindowsPath(rel).drive:
            self.problem(where, f"{key} path {rel!r} is absolute; paths are relative to the dataset folder")
            return None
        if ".." in pp.parts:
            self.problem(where, f"{key} path {rel!r} points outside the dataset folder")
            return None
        full = self.folder / pp
        # A link inside the folder may still lead out of it.
        if not full.resolve().is_relative_to(self.folder.resolve()):
            self.problem(where, f"{key} path {rel!r} leads outside the dataset folder (through a link)")
            return None
        if not full.is_file():
            self.problem(where, f"missing {key} file {rel} (no such file in {self.folder})")
            return None
        if key == "rgb":
            from PIL import Image, UnidentifiedImageError

            try:
                with Image.open(full) as im:
                    im.verify()  # reads the header and checksums, not the pixels
            except (UnidentifiedImageError, OSError, SyntaxError) as e:
                self.problem(where, f"rgb file {rel} is not a readable image: {e}")
                return None
        return str(pp)


# --------------------------------------------------------------------------- the environment


class RiseEnv:
    """The ``Environment`` interface over a RISE dataset.

    ``step(action)`` follows the current state's transition for that action. A state
    without views gives an observation with no cameras; a view without depth or
    segmentation gives zeros and the background label alone.
    """

    def __init__(self, folder: str | Path):
        self.dataset = load_rise(folder)
        ds = self.dataset
        self._types = ds.types
        self._descriptions = {o.name: o.description for o in ds.objects}
        self._edges = {sid: {(t.operator, t.args): t for t in s.transitions} for sid, s in ds.states.items()}
        self._frames: dict[str, tuple[CameraFrame, ...]] = {}
        self._shown = _sensable(self._types) if ds.fully_observable else frozenset()
        self._state: str | None = None
        self._seen: set[str] = set()

    # -- interface -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> Observation:
        """Back to the initial state; ``seed`` is accepted for the interface (a dataset is one world)."""
        self._state = self.dataset.initial
        self._seen = set()
        return self._observe(None)

    def step(self, action: str) -> tuple[Observation, StepInfo]:
        if self._state is None:
            raise BklvaError("step() before reset()")
        here = self._state
        try:
            call = parse_atom(action)
        except BklvaError as e:
            return self._observe(None), StepInfo(False, f"{action}: not an action call ({e.message})")
        t = self._edges[here].get((call.pred, call.args))
        if t is None:
            return self._observe(None), StepInfo(False, f"the dataset has no transition for {action} from state {here!r}")
        self._state = t.to
        if not t.success:
            why = t.reason or "the dataset marks it as failing"
            return self._observe(None), StepInfo(False, f"{action}: {why} (state {here!r})")
        return self._observe(_observed_atom(call)), StepInfo(True)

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
        goal = self.dataset.goal()
        if goal is None:
            raise BklvaError("the dataset gives no goal_pddl", path=str(self.dataset.folder / INDEX))
        state = self.hidden_state
        # With the current state as the known facts, grounding folds every rigid atom to its true value.
        problem = Problem("rise", robot_domain().name, self._types, state, frozenset(), (), goal)
        task = ContingentTask(robot_domain(), problem, {**robot_domain().constants, **self._types})
        return holds(_Grounder(task).ground_formula(goal, {}), state)

    # -- internals ---------------------------------------------------------------------

    def _observe(self, sensed: Atom | None) -> Observation:
        state = self.dataset.states[self._state]
        visible = set(state.visible) | set(state.held)  # what the gripper holds is in view
        self._seen |= visible
        return build_observation(self._types, self._descriptions, state.atoms, visible, self._seen,
                                 self._cameras(state), sensed, self._shown)

    def _cameras(self, state: RiseState) -> tuple[CameraFrame, ...]:
        if state.id not in self._frames:
            self._frames[state.id] = tuple(self._frame(state.id, v) for v in state.views)
        return self._frames[state.id]

    def _frame(self, sid: str, view: RiseView) -> CameraFrame:
        from PIL import Image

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
        return CameraFrame(view.camera, rgb, depth.astype(np.float32), seg.astype(np.int32), labels, intr, pose)


def _load_npy(folder: Path, rel: str, where: str) -> np.ndarray:
    try:
        return np.load(folder / rel, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise BklvaError(f"{where}: {rel} is not a NumPy array file: {e}", path=str(folder / INDEX)) from e


def _observed_atom(call: Atom) -> Atom | None:
    """The atom a sensing action looks at, its schema's ``observe`` with the arguments put in."""
    schema = robot_domain().action(call.pred)
    if schema.observe is None:
        return None
    return schema.observe.substitute({v: a for (v, _), a in zip(schema.params, call.args)})


def _sensable(types: dict[str, str]) -> frozenset[Atom]:
    """Every atom some sensing schema can reveal over these objects (shown outright when fully observable)."""
    return sensable_atoms(types)


# --------------------------------------------------------------------------- export


def export_rise(
    task: str,
    folder: str | Path,
    *,
    seed: int = 0,
    sizes: dict[str, int] | None = None,
    max_states: int = 400,
    trajectories: Iterable[Sequence[str]] = (),
    width: int = 320,
    height: int = 240,
    images: bool = True,
    depth: bool = True,
    min_pixels: int = EnvConfig.min_pixels,
    overwrite: bool = False,
) -> Path:
    """Write a generated task's state graph as a RISE dataset; returns the path of ``rise.json``.

    States are (true atoms, viewpoint) pairs, explored breadth-first from the initial
    state over every ground action, the first ``max_states`` of them, plus every state
    along ``trajectories`` (action sequences from the initial state; each is followed
    until an action is unknown or illegal). A failing action's transition leads back to
    the same state. A legal action whose successor was not explored has no transition.
    ``images=False`` writes no views; ``depth=False`` writes the RGB images alone.
    """
    if max_states < 1:
        raise BklvaError(f"max_states must be at least 1, found {max_states}")
    folder = Path(folder)
    _prepare(folder, overwrite)
    world = make_world(task, seed, sizes)
    g = world_task(world)
    # Sorted, because grounding may visit objects in set order; the ids must not depend on it.
    actions = sorted(g.actions, key=lambda a: a.name)
    Key = tuple[frozenset[Atom], Viewpoint]

    def successor(key: Key, ga) -> Key | None:
        atoms, view = key
        if not applicable(ga, atoms):
            return None
        return (atoms if ga.observe is not None else apply(ga, atoms)), next_view(ga, view)

    start: Key = (frozenset(world.atoms), world.start_view)
    order: list[Key] = [start]
    index: dict[Key, int] = {start: 0}
    queue = deque([start])
    while queue and len(order) < max_states:
        key = queue.popleft()
        for ga in actions:
            nxt = successor(key, ga)
            if nxt is not None and nxt not in index and len(order) < max_states:
                index[nxt] = len(order)
                order.append(nxt)
                queue.append(nxt)
    for trajectory in trajectories:
        key = start
        for name in trajectory:
            ga = g.by_name.get(name)
            nxt = successor(key, ga) if ga is not None else None
            if nxt is None:
                break
            if nxt not in index:
                index[nxt] = len(order)
                order.append(nxt)
            key = nxt
    digits = max(4, len(str(len(order) - 1)))
    ids = [f"s{i:0{digits}d}" for i in range(len(order))]

    renderer = None
    if images:
        try:
            from bklva.envs.render import Renderer

            renderer = Renderer(width, height)
        except ImportError as e:
            raise BklvaError(f"cannot render the views ({e}); export with images=False for a dataset without images") from e
    rendered: dict[tuple, tuple[CameraFrame, ...]] = {}  # many states look alike (reachability is not drawn)
    states = []
    try:
        for sid, key in zip(ids, order):
            atoms, view = key
            scene = scene_state(world, atoms, view)
            views = []
            if renderer is not None:
                rkey = (scene, view)
                if rkey not in rendered:
                    rendered[rkey] = renderer.render(scene, view)
                frames = rendered[rkey]
                visible = set()
                for cam in frames:
                    # Labels with ':' are parts (a cup's content), not objects.
                    visible |= {n for n in cam.visible_objects(min_pixels) if ":" not in n}
                    views.append(_write_view(folder, sid, cam, depth))
            else:
                visible = {b.name for b in scene.bodies if b.visible}
            held = [scene.held] if scene.held else []
            visible |= set(held)
            transitions = []
            for ga in actions:
                if not applicable(ga, atoms):
                    transitions.append({"operator": ga.schema, "args": list(ga.args), "success": False,
                                        "to": sid, "reason": FAILED})
                    continue
                nxt = successor(key, ga)
                if nxt in index:
                    transitions.append({"operator": ga.schema, "args": list(ga.args), "success": True,
                                        "to": ids[index[nxt]]})
            states.append({
                "id": sid,
                "viewpoint": {"mode": view.mode, "target": view.target},
                "views": views,
                "visible": sorted(visible),
                "held": held,
                "atoms": sorted(str(a) for a in atoms),
                "transitions": transitions,
            })
    finally:
        if renderer is not None:
            renderer.close()
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "task": task,
        "seed": seed,
        "sizes": dict(world.params),
        "goal_pddl": _goal_pddl(task),
        "goal_text": world.goal_text,
        "fully_observable": world.fully_observable,
        "objects": [{"name": o.name, "type": o.type, "description": o.description} for o in world.objects],
        "initial": ids[0],
        "states": states,
    }
    path = folder / INDEX
    path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return path


def _goal_pddl(task: str) -> str:
    from bklva.tasks import task_spec

    return task_spec(task).goal_pddl


def _prepare(folder: Path, overwrite: bool) -> None:
    if folder.exists() and not folder.is_dir():
        raise BklvaError(f"{folder} exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()):
        if not overwrite:
            raise BklvaError(f"{folder} is not empty; pass overwrite=True to replace a RISE export there")
        if not (folder / INDEX).is_file():
            # Never delete a folder that does not look like a previous export.
            raise BklvaError(f"{folder} is not empty and holds no {INDEX}; refusing to overwrite it")
        (folder / INDEX).unlink()
        if (folder / "states").is_dir():
            shutil.rmtree(folder / "states")
    folder.mkdir(parents=True, exist_ok=True)


def _write_view(folder: Path, sid: str, cam: CameraFrame, depth: bool) -> dict:
    from PIL import Image

    rel = PurePosixPath("states", sid)
    (folder / rel).mkdir(parents=True, exist_ok=True)
    view: dict[str, Any] = {"camera": cam.name, "rgb": str(rel / f"{cam.name}.png")}
    Image.fromarray(np.ascontiguousarray(cam.rgb, dtype=np.uint8), "RGB").save(folder / view["rgb"])
    if depth:
        view["depth"] = str(rel / f"{cam.name}.depth.npy")
        view["segmentation"] = str(rel / f"{cam.name}.seg.npy")
        np.save(folder / view["depth"], np.asarray(cam.depth, dtype=np.float32), allow_pickle=False)
        np.save(folder / view["segmentation"], np.asarray(cam.segmentation, dtype=np.int32), allow_pickle=False)
        view["labels"] = list(cam.labels)
    view["intrinsics"] = np.asarray(cam.intrinsics, dtype=float).tolist()
    view["pose"] = np.asarray(cam.pose, dtype=float).tolist()
    return view
