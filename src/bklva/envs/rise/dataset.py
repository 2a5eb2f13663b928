"""Reading and checking a RISE dataset folder.

A check runs in four stages, each only when the one before found nothing wrong
(a later stage cannot say anything useful about a document an earlier one rejected):

1. ``rise.json`` is JSON and follows the JSON Schema shipped with bklva
   (``rise.schema.json``, checked with the ``jsonschema`` library): unknown keys,
   wrong types and missing keys are errors with their JSON path;
2. names: object types, predicates, operators, argument types, state ids, the goal;
3. files: every image decodes fully, depth and segmentation arrays load and fit their image;
4. the graph: ``held`` agrees with the atoms, every state is reachable from ``initial``,
   the goal can be reached (and known) over successful transitions.

Warnings (a dataset with warnings still runs): states with no successful transition,
images that are still ``rise new`` placeholders, successful transitions whose
precondition does not hold in their state under the robot domain.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path, PurePosixPath, PureWindowsPath
from types import MappingProxyType
from typing import Any

import numpy as np
from jsonschema import Draft202012Validator
from PIL import Image, UnidentifiedImageError

from bklva.envs.rise.graph import check_graph
from bklva.tasks.scene import Viewpoint
from bklva.errors import BklvaError, did_you_mean
from bklva.outputs import MAX_DATASET_BYTES, read_bytes
from bklva.language.goal import GoalTranslator
from bklva.pddl.model import Atom, Formula
from bklva.pddl.reader import parse_formula
from bklva.tasks import robot_domain
from bklva.tasks.predicates import PREDICATES
from bklva.tasks.world import ROBOT

FORMAT = "rise"
VERSION = 1
INDEX = "rise.json"
SCHEMA = "rise.schema.json"
MAX_REPORTED = 10  # problems quoted in load_rise's error; check_rise returns them all
FAILED = "its precondition does not hold in this state"
PLACEHOLDER_KEY = "bklva-rise"  # PNG text chunk that marks an image written by ``rise new``
PLACEHOLDER_VALUE = "placeholder"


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
    # Another viewpoint of the same state, shown only by a look at a position (``RiseEnv``):
    # the ordinary observation of the state leaves it out.
    extra: bool = False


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
    note: str = ""


@dataclass(frozen=True, eq=False)
class RiseDataset:
    folder: Path
    task: str  # the dataset's own name for its task (the folder's name when it gives none)
    goal_pddl: str
    goal_text: str
    fully_observable: bool
    objects: tuple[RiseObject, ...]
    initial: str
    states: Mapping[str, RiseState]  # read-only, in file order
    seed: int | None = None
    sizes: Mapping[str, int] = field(default_factory=dict)  # as given, else objects per type

    @property
    def types(self) -> dict[str, str]:
        out = {o.name: o.type for o in self.objects}
        out[ROBOT] = "robot"
        return out

    @property
    def index(self) -> Path:
        return self.folder / INDEX

    def goal(self) -> Formula:
        """The goal, lifted, over the dataset's objects."""
        return parse_formula(self.goal_pddl, robot_domain(), self.types, f"{self.index}: goal_pddl")


@dataclass(frozen=True)
class RiseCheck:
    """What ``check_rise`` found: ``problems`` make the dataset unusable, ``warnings`` do not."""

    problems: tuple[str, ...]
    warnings: tuple[str, ...]
    dataset: RiseDataset | None  # None when there are problems

    @property
    def ok(self) -> bool:
        return not self.problems


def parse_atom(text: str) -> Atom:
    """``"(on cup1 table1)"`` -> ``Atom("on", ("cup1", "table1"))``; also reads action calls."""
    s = text.strip() if isinstance(text, str) else ""
    parts = s[1:-1].split() if s.startswith("(") and s.endswith(")") else []
    if not parts or any("(" in p or ")" in p for p in parts):
        raise BklvaError(f"{text!r} is not an atom: expected '(predicate arg ...)' without nesting")
    return Atom(parts[0].lower(), tuple(p.lower() for p in parts[1:]))


@lru_cache(maxsize=1)
def rise_schema() -> dict:
    """The JSON Schema of ``rise.json`` (format version 1), as shipped with bklva."""
    return json.loads((resources.files("bklva.envs.rise") / SCHEMA).read_text(encoding="utf-8"))


def schema_path() -> Path:
    """Where the schema file is installed (for editors and other validators)."""
    return Path(str(resources.files("bklva.envs.rise") / SCHEMA))


# --------------------------------------------------------------------------- reading and validating


def check_rise(folder: str | Path, *, files: bool = True, graph: bool = True) -> RiseCheck:
    """Check the dataset at ``folder``: every problem and warning, and the dataset when it is valid.

    ``files=False`` skips opening the images and arrays; ``graph=False`` skips the graph
    checks (reachability, the goal, ``held``) - ``rise fill`` works on datasets that are
    still being written.
    """
    return _Reader(Path(folder)).read(files=files, graph=graph)


def validate_rise(folder: str | Path) -> list[str]:
    """Every problem found in the dataset at ``folder``; an empty list means it is valid."""
    return list(check_rise(folder).problems)


def load_rise(folder: str | Path, *, files: bool = True, graph: bool = True) -> RiseDataset:
    """Read and check a dataset; raises ``BklvaError`` quoting its first problems."""
    reader = _Reader(Path(folder))
    result = reader.read(files=files, graph=graph)
    if result.problems:
        problems = result.problems
        shown = "\n".join("  " + p for p in problems[:MAX_REPORTED])
        more = f"\n  ... and {len(problems) - MAX_REPORTED} more" if len(problems) > MAX_REPORTED else ""
        noun = "problem" if len(problems) == 1 else "problems"
        raise BklvaError(f"not a valid RISE dataset ({len(problems)} {noun}; 'bklva rise check' lists them all):"
                         f"\n{shown}{more}", path=str(reader.index), line=reader.json_line)
    assert result.dataset is not None
    return result.dataset


MAX_DEPTH = 64  # nesting of a RISE index: bklva's own are 6 deep; deeper is refused before the schema walks it


def _depth(doc: Any) -> int:
    """The nesting depth of parsed JSON, iteratively (a deep document must not exhaust the stack)."""
    deepest, stack = 0, [(doc, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if d > MAX_DEPTH:
            return d
        if isinstance(node, dict):
            stack.extend((v, d + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, d + 1) for v in node)
    return deepest


def _json_path(parts: Sequence[Any]) -> str:
    out = "$"
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _type_list(domain) -> str:
    return "; ".join(domain.type_hierarchy().splitlines())


class _Reader:
    """One pass over ``rise.json`` that builds the dataset and collects every problem."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.index = folder / INDEX
        self.problems: list[str] = []
        self.warnings: list[str] = []
        self.json_line: int | None = None
        self.domain = robot_domain()

    def problem(self, where: str, msg: str) -> None:
        self.problems.append(f"{self.index}: {where + ': ' if where else ''}{msg}")

    def warn(self, where: str, msg: str) -> None:
        self.warnings.append(f"{self.index}: {where + ': ' if where else ''}{msg}")

    def _result(self, dataset: RiseDataset | None) -> RiseCheck:
        return RiseCheck(tuple(self.problems), tuple(self.warnings), None if self.problems else dataset)

    def read(self, *, files: bool = True, graph: bool = True) -> RiseCheck:
        if not self.folder.is_dir():
            self.problems.append(f"{self.folder}: no such folder")
            return self._result(None)
        if not self.index.exists():
            self.problems.append(f"{self.index}: no such file (a RISE folder holds its index in {INDEX})")
            return self._result(None)
        try:
            # Bounded: a FIFO or device is refused unread, a huge file by its size.
            text = read_bytes(self.index, f"the RISE index {INDEX}", max_bytes=MAX_DATASET_BYTES).decode("utf-8")
            doc = json.loads(text)
        except BklvaError as e:
            self.problems.append(f"{self.index}: {e.message}")
            return self._result(None)
        except UnicodeDecodeError as e:
            self.problems.append(f"{self.index}: cannot be read: not UTF-8 text (byte {e.start})")
            return self._result(None)
        except json.JSONDecodeError as e:
            self.json_line = e.lineno
            self.problems.append(f"{self.index}:{e.lineno}: malformed JSON: {e.msg} (column {e.colno})")
            return self._result(None)
        except RecursionError:
            doc = None
        if doc is None or _depth(doc) > MAX_DEPTH:
            self.problems.append(f"{self.index}: nested more than {MAX_DEPTH} levels deep (a RISE index is about 6)")
            return self._result(None)
        self._schema(doc)
        if self.problems:
            return self._result(None)
        dataset = self._dataset(doc)
        if self.problems or dataset is None:
            return self._result(None)
        if files:
            self._files(dataset)
        if graph and not self.problems:
            check_graph(dataset, self)
        return self._result(dataset)

    # -- stage 1: the schema ---------------------------------------------------------------

    def _schema(self, doc: Any) -> None:
        validator = Draft202012Validator(rise_schema())
        errors = sorted(validator.iter_errors(doc), key=lambda e: (list(map(str, e.absolute_path)), e.validator))
        for e in errors:
            path = list(e.absolute_path)
            where = _json_path(path)
            v, inst = e.validator, e.instance
            if v == "additionalProperties" and isinstance(inst, dict):
                allowed = sorted(e.schema.get("properties", {}))
                for key in sorted(set(inst) - set(allowed)):
                    self.problem(_json_path([*path, key]), f"unknown key {key!r}{did_you_mean(key, allowed)}; "
                                                           f"allowed here: {', '.join(allowed)}")
            elif v == "required":
                missing = e.message.split("'")[1] if "'" in e.message else e.message
                self.problem(where, f"missing required key {missing!r}")
            elif v == "const" and path == ["version"]:
                self.problem(where, f"unsupported format version {_short(inst)}; this bklva reads version {VERSION}")
            elif v == "const":
                self.problem(where, f"must be {_short(e.validator_value)}, found {_short(inst)}")
            elif v == "type":
                want = e.validator_value if isinstance(e.validator_value, str) else " or ".join(e.validator_value)
                self.problem(where, f"must be {'an' if want[0] in 'aeiou' else 'a'} {want}, found {_short(inst)}")
            elif v == "pattern" and e.validator_value == rise_schema()["$defs"]["atom"]["pattern"]:
                self.problem(where, f"{_short(inst)} is not an atom: write \"(predicate arg ...)\", without nesting")
            elif v == "pattern":
                self.problem(where, f"{_short(inst)} is not a name: letters, digits, '_' and '-', starting with a letter")
            elif v == "minItems" and path == ["states"]:
                self.problem(where, "a dataset needs at least one state")
            else:
                self.problem(where, e.message)

    # -- stage 2: names ------------------------------------------------------------------------

    def _dataset(self, doc: dict) -> RiseDataset | None:
        objects = self._objects(doc["objects"])
        types = {o.name: o.type for o in objects}
        types[ROBOT] = "robot"
        ids: list[str] = []
        for i, s in enumerate(doc["states"]):
            if s["id"] in ids:
                self.problem(f"$.states[{i}].id", f"duplicate state id {s['id']!r}")
            ids.append(s["id"])
        known = set(ids)
        states = {}
        for i, s in enumerate(doc["states"]):
            state = self._state(i, s, types, known)
            if state is not None and state.id not in states:
                states[state.id] = state
        initial = doc["initial"]
        if initial not in known:
            self.problem("$.initial", f"unknown initial state {initial!r}{did_you_mean(initial, known)}")
        goal_pddl = doc["goal_pddl"]

        try:
            parse_formula(goal_pddl, self.domain, types, "goal_pddl")
        except BklvaError as e:
            msg = e.message
            if "predicate" in msg:
                msg += f"; predicates: {', '.join(sorted(self.domain.predicates))}"
            self.problem("$.goal_pddl", msg)
        if self.problems:
            return None
        sizes = doc.get("sizes")
        if sizes is None:
            counted: dict[str, int] = {}
            for o in objects:
                counted[o.type] = counted.get(o.type, 0) + 1
            sizes = dict(sorted(counted.items()))
        return RiseDataset(self.folder, doc.get("task") or self.folder.resolve().name, goal_pddl,
                           doc.get("goal_text", ""), doc.get("fully_observable", False), tuple(objects), initial,
                           MappingProxyType(states), doc.get("seed"), MappingProxyType(dict(sizes)))

    def _objects(self, items: list) -> list[RiseObject]:
        out: list[RiseObject] = []
        names: set[str] = {ROBOT}
        choices = sorted(t for t in self.domain.types if t != "robot")
        for i, o in enumerate(items):
            name, typ = o["name"].lower(), o["type"].lower()
            where = f"$.objects[{i}]"
            if name in names:
                self.problem(where, f"duplicate object name {name!r}" + (" (the robot is implicit)" if name == ROBOT else ""))
                continue
            if typ not in choices:
                self.problem(where + ".type", f"unknown type {typ!r}{did_you_mean(typ, choices)}; the robot domain's "
                                              f"types: {_type_list(self.domain)}")
                continue
            names.add(name)
            out.append(RiseObject(name, typ, o.get("description", "")))
        return out

    def _names(self, s: dict, key: str, where: str, types: dict[str, str]) -> tuple[str, ...]:
        out = []
        for j, n in enumerate(s.get(key, [])):
            n = n.lower()
            if n not in types or n == ROBOT:
                self.problem(f"{where}.{key}[{j}]", f"unknown object {n!r}{did_you_mean(n, types)}")
            else:
                out.append(n)
        return tuple(out)

    def _state(self, i: int, s: dict, types: dict[str, str], known: set[str]) -> RiseState | None:
        sid = s["id"]
        where = f"$.states[{i}]"
        before = len(self.problems)
        views = self._views(s.get("views", []), where)
        visible = self._names(s, "visible", where, types)
        held = self._names(s, "held", where, types)
        atoms = set()
        for j, text in enumerate(s["atoms"]):
            atom = self._atom(text, f"{where}.atoms[{j}]", types)
            if atom is not None:
                atoms.add(atom)
        transitions = []
        seen: dict[tuple, int] = {}
        for j, t in enumerate(s.get("transitions", [])):
            tw = f"{where}.transitions[{j}]"
            tr = self._transition(t, tw, types, known)
            if tr is None:
                continue
            key = (tr.operator, tr.args)
            if key in seen:
                self.problem(tw, f"a second transition for {tr.action} (the first is transitions[{seen[key]}]); "
                                 f"each action of a state has one outcome")
                continue
            seen[key] = j
            transitions.append(tr)
        vp = s.get("viewpoint")
        viewpoint = Viewpoint(vp["mode"], vp.get("target")) if vp else None
        if len(self.problems) > before:
            return None
        return RiseState(sid, tuple(views), visible, held, frozenset(atoms), tuple(transitions), viewpoint,
                         s.get("note", ""))

    def _atom(self, text: str, where: str, types: dict[str, str]) -> Atom | None:
        atom = parse_atom(text)  # the schema's pattern has made sure it reads
        preds = self.domain.predicates
        if atom.pred not in preds:
            self.problem(where, f"atom {text}: unknown predicate {atom.pred!r}{did_you_mean(atom.pred, preds)}; "
                                f"predicates: {', '.join(sorted(preds))}")
            return None
        if not self._args_fit(atom.args, preds[atom.pred], f"atom {text}", where, types):
            return None
        return atom

    def _args_fit(self, args: tuple[str, ...], argtypes: Sequence[str], what: str, where: str,
                  types: dict[str, str]) -> bool:
        if len(args) != len(argtypes):
            self.problem(where, f"{what}: takes {len(argtypes)} argument(s) ({', '.join(argtypes)}), found {len(args)}")
            return False
        ok = True
        for a, t in zip(args, argtypes):
            if a not in types:
                self.problem(where, f"{what}: unknown object {a!r}{did_you_mean(a, types)}")
                ok = False
            elif not self.domain.is_subtype(types[a], t):
                self.problem(where, f"{what}: {a!r} is a {types[a]}, not a {t}; types: {_type_list(self.domain)}")
                ok = False
        return ok

    def _transition(self, t: dict, where: str, types: dict[str, str], known: set[str]) -> RiseTransition | None:
        op, args = t["operator"].lower(), tuple(a.lower() for a in t["args"])
        call = "(" + " ".join((op, *args)) + ")"
        names = [a.name for a in self.domain.actions]
        if op not in names:
            self.problem(f"{where}.operator", f"unknown operator {op!r}{did_you_mean(op, names)}; "
                                              f"operators: {', '.join(names)}")
            return None
        schema = self.domain.action(op)
        params = ", ".join(f"{v} - {ty}" for v, ty in schema.params)
        if not self._args_fit(args, [ty for _, ty in schema.params], f"{call} ({op} takes {params})", f"{where}.args",
                              types):
            return None
        to = t["to"]
        if to not in known:
            self.problem(f"{where}.to", f"{call}: transition to an unknown state {to!r}{did_you_mean(to, known)}")
            return None
        return RiseTransition(op, args, t["success"], to, t.get("reason", ""))

    def _views(self, items: list, where: str) -> list[RiseView]:
        out = []
        cameras: set[str] = set()
        for i, v in enumerate(items):
            vw = f"{where}.views[{i}]"
            cam = v["camera"]
            if cam in cameras:
                self.problem(vw, f"a second view from camera {cam!r}")
                continue
            cameras.add(cam)
            rgb = self._path(v["rgb"], "rgb", vw)
            depth = self._path(v.get("depth"), "depth", vw)
            seg = self._path(v.get("segmentation"), "segmentation", vw)
            labels = v.get("labels", [""])
            if "labels" in v and seg is None:
                self.warn(vw, "'labels' without 'segmentation' are not used")
            intr, pose = v.get("intrinsics"), v.get("pose")
            if rgb is not None:
                out.append(RiseView(cam, rgb, depth, seg, tuple(labels),
                                    None if intr is None else tuple(tuple(float(x) for x in r) for r in intr),
                                    None if pose is None else tuple(tuple(float(x) for x in r) for r in pose),
                                    bool(v.get("extra", False))))
        return out

    def _path(self, rel: str | None, key: str, where: str) -> str | None:
        if rel is None:
            return None
        where = f"{where}.{key}"
        if "\\" in rel:
            self.problem(where, f"path {rel!r}: use '/' as the separator")
            return None
        pp = PurePosixPath(rel)
        if pp.is_absolute() or PureWindowsPath(rel).drive:
            self.problem(where, f"path {rel!r} is absolute; paths are relative to the dataset folder")
            return None
        if ".." in pp.parts:
            self.problem(where, f"path {rel!r} points outside the dataset folder")
            return None
        return str(pp)

    # -- stage 3: files ------------------------------------------------------------------------

    def _files(self, ds: RiseDataset) -> None:
        root = self.folder.resolve()
        decoded: dict[str, tuple[int, int] | None] = {}  # many states may share one image file
        for i, state in enumerate(ds.states.values()):
            for j, view in enumerate(state.views):
                vw = f"$.states[{i}].views[{j}]"
                size = None
                for key, rel in (("rgb", view.rgb), ("depth", view.depth), ("segmentation", view.segmentation)):
                    if rel is None:
                        continue
                    full = self.folder / rel
                    # A link inside the folder may still lead out of it.
                    if not full.resolve().is_relative_to(root):
                        self.problem(f"{vw}.{key}", f"path {rel!r} leads outside the dataset folder (through a link)")
                        continue
                    if not full.is_file():
                        self.problem(f"{vw}.{key}", f"missing {key} file {rel} (no such file in {self.folder})")
                        continue
                    if key == "rgb":
                        if rel not in decoded:
                            try:
                                with Image.open(full) as im:
                                    im.load()  # decodes every pixel: a truncated file fails here
                                    decoded[rel] = im.size
                                    if im.info.get(PLACEHOLDER_KEY) == PLACEHOLDER_VALUE:
                                        self.warn(f"{vw}.rgb", f"{rel} is still a placeholder from 'bklva rise new'; "
                                                               f"replace it with a photograph")
                            except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
                                self.problem(f"{vw}.rgb", f"{rel} is not a readable image: {e}")
                                decoded[rel] = None
                        size = decoded[rel]
                        continue
                    try:
                        arr = np.load(full, allow_pickle=False)
                    except (OSError, ValueError, EOFError) as e:
                        self.problem(f"{vw}.{key}", f"{rel} is not a NumPy array file: {e}")
                        continue
                    if size is not None and arr.shape != (size[1], size[0]):
                        self.problem(f"{vw}.{key}", f"{rel} is {'x'.join(map(str, arr.shape[::-1]))} but the image "
                                                    f"is {size[0]}x{size[1]}")
                    elif key == "depth" and not np.issubdtype(arr.dtype, np.floating):
                        self.problem(f"{vw}.depth", f"{rel} holds {arr.dtype} values; depth is float metres")
                    elif key == "segmentation":
                        if not np.issubdtype(arr.dtype, np.integer):
                            self.problem(f"{vw}.segmentation", f"{rel} holds {arr.dtype} values; segmentation holds "
                                                               f"integer indices into 'labels'")
                        elif arr.size and (arr.min() < 0 or arr.max() >= len(view.labels)):
                            self.problem(f"{vw}.segmentation", f"{rel}: indices run from {int(arr.min())} to "
                                                               f"{int(arr.max())} but there are {len(view.labels)} labels")


def translate_dataset_goal(text: str, dataset: RiseDataset, model, *, max_attempts: int = 3):
    """Translate a goal in words into a formula over ``dataset``'s objects (as ``translate_goal``
    does for a task), checked against the robot domain; raises ``GoalTranslationError``."""

    descriptions = {n: p.prompt for n, p in PREDICATES.items() if p.prompt}
    descriptions.update({n: f"the robot's own state ({n})" for n, p in PREDICATES.items() if p.kind == "robot"})
    return GoalTranslator(model, robot_domain(), descriptions=descriptions,
                          max_attempts=max_attempts).translate(text, dataset.types)


def dumps_index(doc: Any, indent: str = "") -> str:
    """``rise.json`` text for people: one line for a list of names or atoms, for a transition and for a
    view that fit in 120 columns; everything else nested one space a level (as in docs/rise.md)."""
    one = json.dumps(doc)
    if not isinstance(doc, (dict, list)) or (len(one) + len(indent) <= 120 and not _holds_list_of_objects(doc)):
        return one
    inner = indent + " "
    if isinstance(doc, list):
        return "[\n" + ",\n".join(inner + dumps_index(v, inner) for v in doc) + "\n" + indent + "]"
    return "{\n" + ",\n".join(f"{inner}{json.dumps(k)}: {dumps_index(v, inner)}" for k, v in doc.items()) + "\n" + indent + "}"


def _holds_list_of_objects(doc: Any) -> bool:
    values = doc.values() if isinstance(doc, dict) else doc
    return any(isinstance(v, list) and any(isinstance(x, dict) for x in v) for v in values) or (
        isinstance(doc, list) and any(isinstance(x, dict) and len(x) > 3 for x in doc))
