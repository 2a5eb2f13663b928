"""Import a dataset of the paper's reference implementation (its mock Spot environment).

The reference publishes its datasets (``mock_env_data/<Env>/`` of ``bdaiinstitute/predicators``)
as ``transition_system.yaml`` and ``state_info/<sid>/`` (``state_metadata.yaml``,
``image_metadata.yaml`` and one image per view); ``bklva.envs.rise.mockspot`` reads that
layout, key by key. Its earlier code kept a folder like this, still read::

    SRC/graph.json                    "observations" and "transitions" (below)
    SRC/transition_system.json        optional: "objects", "states" with their atoms, "transitions"
    SRC/images/<state>/rgb.npy        (H, W, 3) uint8, or floats in [0, 1]
    SRC/images/<state>/depth.npy      optional: (H, W) float32, metres

``graph.json``::

    {"observations": {"<state>": {"gripper_open": true, "objects_in_view": [...], "objects_in_hand": [...]}},
     "transitions":  {"<state>": {"<Operator>(<arg>, ...)": "<next state>", ...}}}

Its transitions name the operator, alone (as the reference's graph.json stores them) or with
the arguments in parentheses (``Op(robot, cup1)``, or ``Op(robot:robot, cup1:container)`` as
the reference prints ground operators). An operator named alone is resolved to the one call
of it whose precondition holds in the source state and whose effects (in bklva's domain)
lead to the target state's atoms; none or several is an error. Every reference transition
is a successful one.

Both layouts are read into one ``Source`` and mapped to the robot domain by the tables below
(``_Conversion``); anything that does not map is an error that names it. The reference's types
(movable_object, container, ...) are coarser than bklva's, so each object's bklva type comes
from ``types`` (``--type NAME=TYPE``), else from its name when the name, without trailing
digits, or its last ``_`` word, is a bklva type (``cup1`` and ``red_cup`` are cups, ``drawer``
a drawer). What the reference states and bklva's types cannot hold is left out and said so
(``ImportResult.notes``): an atom about an object bklva types as fixed (the reference's
``target`` is a movable container with ``On(target, table)``; bklva's receptacle is immovable)
when it holds in every state - if it changes, the dataset moves the object and the import
asks for a movable type; a transition whose arguments are not of the bklva operator's types
(``MoveToHandViewObject(robot, target)``), and the states only such transitions reach. What
the robot holds comes from the ``Holding`` atoms (the reference's ``objects_in_hand`` is often
empty while holding); an ``objects_in_hand`` that names something else is an error.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from PIL import Image

from bklva.envs.rise.dataset import FORMAT, INDEX, VERSION, dumps_index
from bklva.envs.rise.dataset import load_rise
from bklva.envs.rise.export import _check_target, _clear
from bklva.envs.rise.graph import _ground_actions, _rigid_atoms, all_calls, precondition_holds
from bklva.envs.rise.mockspot import ImageSource, Source, is_mock_env, read_mock_env
from bklva.errors import BklvaError, did_you_mean
from bklva.outputs import MAX_DATASET_BYTES, read_bytes, write_atomic
from bklva.pddl.ground import applicable, apply
from bklva.pddl.model import Atom
from bklva.tasks import robot_domain
from bklva.tasks import task_spec
from bklva.tasks.library import property_atoms
from bklva.tasks.world import ROBOT

# Reference operator -> (bklva operator, which reference arguments it keeps, in order).
OPERATORS: dict[str, tuple[str, tuple[int, ...]]] = {
    "MoveToReachObject": ("movetoreachobject", (0, 1)),
    "MoveToHandViewObject": ("movetohandviewobject", (0, 1)),
    "MoveToHandViewObjectInContainer": ("movetohandviewobject", (0, 1)),
    "MoveToBodyViewObject": ("movetobodyviewobject", (0, 1)),
    "MoveToHandViewObjectFromTop": ("movetohandviewobjectfromtop", (0, 1)),
    "MoveToHandObserveObjectFromTop": ("movetohandviewobjectfromtop", (0, 1)),
    "PickObjectFromTop": ("pickobjectfromtop", (0, 1, 2)),
    "PickObjectFromContainer": ("pickobjectfromcontainer", (0, 1, 2)),
    "PlaceObjectOnTop": ("placeobjectontop", (0, 1, 2)),
    "DropObjectInside": ("placeobjectinside", (0, 1, 2)),
    "OpenDrawer": ("opendrawer", (0, 1)),
    "CloseDrawer": ("closedrawer", (0, 1)),
    "ObserveDrawerContentFindEmpty": ("observedrawercontent", (0, 1)),
    "ObserveDrawerContentFindNotEmpty": ("observedrawercontent", (0, 1)),
    "ObserveCupContent": ("observecupcontent", (0, 1)),  # bklva adds the surface the cup stands on
}
REFERENCE_ARITY = {"MoveToHandViewObjectInContainer": 3, "PickObjectFromTop": 3, "PickObjectFromContainer": 3,
                   "PlaceObjectOnTop": 3, "DropObjectInside": 3}
# Reference predicate -> bklva predicate (same arguments), or None: dropped, because bklva
# derives it (closed world, type properties) or because it is the agent's belief, not the world.
PREDICATES: dict[str, str | None] = {
    "On": "on", "Inside": "inside", "NotInsideAnyContainer": "notinsideanycontainer", "HandEmpty": "handempty",
    "Holding": "holding", "Reachable": "reachable", "InHandView": "inhandview", "InView": "inview",
    "Blocking": "blocking", "NotBlocked": "notblocked", "DrawerOpen": "draweropen",
    "InHandViewFromTop": "inhandviewfromtop", "ContainerEmpty": "containerempty",
    "NotContainingWater": "containerempty",
    "IsPlaceable": None, "HasFlatTopSurface": None,  # bklva gives type properties itself
    "NEq": None, "FitsInXY": None, "TopAbove": None, "NotHolding": None, "DrawerClosed": None,
    "IsNotPlaceable": None, "IsSweeper": None, "ContainerReadyForSweeping": None, "RobotReadyForSweeping": None,
    "IsScale": None, "ContainingWater": None, "ContainingWaterKnown": None, "ContainingWaterUnknown": None,
}
BELIEF_PREFIXES = ("Known_", "Unknown_", "BelieveTrue_", "BelieveFalse_")
# bklva's moves that turn a camera to an object (movable only, in its domain) and the atoms they
# make: the reference also turns them to fixed objects (a drawer, a box), which changes only the view.
VIEW_MOVES = frozenset({"movetohandviewobject", "movetobodyviewobject", "movetohandviewobjectfromtop"})
VIEW_PREDICATES = frozenset({"inhandview", "inview", "inhandviewfromtop"})
_CALL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\((.*)\))?\s*$")


@dataclass(frozen=True)
class ImportResult:
    path: Path  # the rise.json written
    states: int
    transitions: int
    dropped_predicates: tuple[str, ...]  # reference predicates left out (belief or derived)
    notes: tuple[str, ...] = ()  # what the import derived or left out, one line each
    layout: str = "graph.json"  # "transition_system.yaml" (the published layout) or "graph.json"
    reference_optimal: int | None = None  # the length of the dataset's own optimal_path, when it has one


def _call(text: str, what: str) -> tuple[str, tuple[str, ...]]:
    """``"On(cup1:container, table:immovable_object)"`` -> ``("On", ("cup1", "table"))``."""
    m = _CALL.match(text) if isinstance(text, str) else None
    if m is None:
        raise BklvaError(f"{what} {_short(text)} does not read as Name(arg, ...)")
    args = tuple(a.split(":")[0].strip() for a in (m.group(2) or "").split(",") if a.strip())
    return m.group(1), args if m.group(2) is not None else None


def import_reference(src: str | Path, out: str | Path, *, goal_pddl: str | None = None, task: str | None = None,
                     goal_text: str | None = None, types: dict[str, str] | None = None,
                     initial: str | None = None, overwrite: bool = False) -> ImportResult:
    """Convert a reference-implementation folder ``src`` into a bklva RISE dataset at ``out``.

    ``src`` is in the layout the reference publishes (``transition_system.yaml`` and
    ``state_info/``, read by ``bklva.envs.rise.mockspot``) or its earlier one (``graph.json``).
    The goal is ``goal_pddl`` (with ``goal_text``), or that of bklva task ``task``. The
    result is checked as ``bklva rise check`` would; a problem raises ``BklvaError``
    (the folder stays written, to be fixed by hand).
    """
    src, out = Path(src), Path(out)
    if goal_pddl is None and task is None:
        raise BklvaError("the reference format holds no goal in bklva's terms: give goal_pddl (--goal) or a task")
    if task is not None and goal_pddl is None:
        spec = task_spec(task)
        goal_pddl, goal_text = spec.goal_pddl, goal_text if goal_text is not None else spec.goal_text
    if not src.is_dir():
        raise BklvaError("not a folder (a reference dataset is a folder with transition_system.yaml and "
                         "state_info/, or graph.json and images/)", path=str(src))
    source = read_mock_env(src) if is_mock_env(src) else _read_graph_json(src)
    c = _Conversion(source, types or {})
    c.objects()
    c.atoms()
    c.held()
    c.transitions()
    start = initial if initial is not None else ("0" if "0" in source.ids else source.ids[0])
    if start not in source.ids:
        raise BklvaError(f"initial state {start!r} is not in the reference dataset{did_you_mean(start, source.ids)}")
    c.merge_views(start)
    kept = c.reachable(start)
    _check_target(out, overwrite)
    _clear(out, overwrite)
    doc = {"format": FORMAT, "version": VERSION, "task": task or src.resolve().name, "goal_pddl": goal_pddl}
    if goal_text:
        doc["goal_text"] = goal_text
    doc.update({"objects": c.object_docs, "initial": _state_id(start), "states": c.state_docs(out, kept)})
    path = out / INDEX
    write_atomic(path, dumps_index(doc) + "\n", "the RISE index", follow_symlinks=False)
    try:
        load_rise(out)  # the same check as 'bklva rise check'
    except BklvaError as e:
        hints = c.cup_hints()
        if not hints:
            raise
        raise BklvaError(f"{e}\n  hint: {hints}") from None
    return ImportResult(path, len(kept), sum(len(s["transitions"]) for s in doc["states"]), tuple(sorted(c.dropped)),
                        tuple(source.notes + c.notes), "transition_system.yaml" if is_mock_env(src) else "graph.json",
                        source.optimal_path)


def _read_graph_json(src: Path) -> Source:
    """The earlier layout: ``graph.json`` (observations, transitions) and ``transition_system.json``."""
    graph_path = src / "graph.json"
    graph = _read_json(graph_path)
    ts_path = src / "transition_system.json"
    ts = _read_json(ts_path) if ts_path.is_file() else {}
    for doc, path, keys in ((graph, graph_path, ("observations", "transitions")), (ts, ts_path, ())):
        if not isinstance(doc, dict):
            raise BklvaError("the top level must be a JSON object", path=str(path))
        for key in keys:
            if not isinstance(doc.get(key), dict):
                raise BklvaError(f"needs an object {key!r} keyed by state id", path=str(path))
    observations: dict = graph["observations"]
    ids = [str(k) for k in observations]
    if not ids:
        raise BklvaError("no states in 'observations'", path=str(graph_path))
    ts_objects = ts.get("objects", {}) if isinstance(ts.get("objects"), dict) else {}
    ts_states = ts.get("states", {}) if isinstance(ts.get("states"), dict) else {}
    source = Source(src, str(ts_path), ids, {}, {}, {}, {}, {}, [], convert_legacy_images=_convert_images)
    for name, spec in ts_objects.items():
        source.ref_types[str(name)] = spec.get("type") if isinstance(spec, dict) else None
    for sid, o in observations.items():
        sid = _safe_id(str(sid), str(graph_path))
        if not isinstance(o, dict) or not all(isinstance(o.get(k, []), list) and all(isinstance(n, str) for n in o.get(k, []))
                                              for k in ("objects_in_view", "objects_in_hand")):
            raise BklvaError(f"observations.{sid}: must be an object with lists objects_in_view and objects_in_hand "
                             f"of names", path=str(graph_path))
        source.visible[sid], source.held[sid] = list(o.get("objects_in_view", [])), list(o.get("objects_in_hand", []))
        source.obs_where[sid] = str(graph_path)
        for name in source.visible[sid] + source.held[sid]:
            source.ref_types.setdefault(name, None)
        raw = ts_states.get(sid, {}).get("atoms") if isinstance(ts_states.get(sid), dict) else None
        if not isinstance(raw, list):
            raise BklvaError(f"state {sid!r} has no atoms: graph.json holds none, and transition_system.json "
                             f"{'has no entry for it' if ts else 'is missing'} (\"states\": {{\"{sid}\": {{\"atoms\": [...]}}}})",
                             path=str(src))
        source.atoms[sid] = raw
    source.ref_types.pop(ROBOT, None)
    if isinstance(ts.get("transitions"), list):
        for i, t in enumerate(ts["transitions"]):
            if not (isinstance(t, list) and len(t) == 3 and isinstance(t[1], dict)):
                raise BklvaError(f"transitions[{i}] must be [source, {{\"name\": ..., \"objects\": [...]}}, target]",
                                 path=str(ts_path))
            source.transitions.append((str(t[0]), t[1].get("name"), tuple(str(a).split(":")[0] for a in
                                                                        t[1].get("objects") or ()), str(t[2]),
                                       f"{ts_path}: transitions[{i}]"))
    else:
        for sid, outs in graph["transitions"].items():
            if not isinstance(outs, dict):
                raise BklvaError(f"transitions of state {sid!r} must map an operator call to a state", path=str(graph_path))
            for key, dst in outs.items():
                op, args = _call(key, f"state {sid!r}: transition")
                source.transitions.append((str(sid), op, args, str(dst), str(graph_path)))
    return source


class _Conversion:
    """The mapping of a read reference dataset onto the robot domain, step by step."""

    def __init__(self, source: Source, types: dict[str, str]):
        self.source = source
        self.given = {k.lower(): v.lower() for k, v in types.items()}
        self.domain = robot_domain()
        self.dropped: set[str] = set()
        self.notes: list[str] = []
        self.atom_sets: dict[str, set[Atom]] = {}
        self.held_by: dict[str, list[str]] = {}
        self.edges: dict[str, dict[tuple, str]] = {sid: {} for sid in source.ids}
        self.view_merges: list[tuple[str, str, str]] = []  # (state, state, the view move between them)
        self.members: dict[str, list[str]] = {sid: [sid] for sid in source.ids}  # a kept state -> what it merges

    def objects(self) -> None:
        domain, src = self.domain, self.source
        bklva_types = sorted(t for t in domain.types if t != "robot")
        objects, untyped = [], []
        for name in sorted(set(src.ref_types) - {ROBOT}):
            typ = self.given.get(name.lower()) or _type_from_name(name, bklva_types)
            if typ is None:
                ref = src.ref_types.get(name)
                untyped.append(f"{name}" + (f" (reference type {ref})" if ref else ""))
            elif typ not in bklva_types:
                raise BklvaError(f"type {typ!r} for {name!r} is not a type of the robot domain"
                                 f"{did_you_mean(typ, bklva_types)}; types: {'; '.join(domain.type_hierarchy().splitlines())}")
            else:
                objects.append({"name": name.lower(), "type": typ, "description": name.replace("_", " ")})
        if untyped:
            raise BklvaError(f"no bklva type for {', '.join(untyped)}: give each one, e.g. --type "
                             f"{untyped[0].split()[0]}=cup; types: {'; '.join(domain.type_hierarchy().splitlines())}")
        unknown_types = sorted(set(self.given) - {o["name"] for o in objects})
        if unknown_types:
            raise BklvaError(f"--type names {', '.join(unknown_types)}, which the reference dataset does not have")
        self.object_docs = objects
        self.types = {**{o["name"]: o["type"] for o in objects}, ROBOT: "robot"}
        self.props = sorted(str(a) for a in property_atoms([SimpleNamespace(**o) for o in objects], domain))

    def _fits(self, pred: str, args: tuple[str, ...]) -> bool:
        params = self.domain.predicates.get(pred)
        return params is not None and len(params) == len(args) and all(
            a in self.types and self.domain.is_subtype(self.types[a], t) for a, t in zip(args, params))

    def atoms(self) -> None:
        src, unfit = self.source, {}
        for sid in src.ids:
            out_atoms = set()
            for text in src.atoms[sid]:
                pred, args = _call(text, f"{src.index}: state {sid!r}: atom")
                if pred.startswith(BELIEF_PREFIXES) or PREDICATES.get(pred, "") is None:
                    self.dropped.add(pred)
                    continue
                if pred not in PREDICATES:
                    raise BklvaError(f"state {sid!r}: predicate {pred!r} of atom {_short(text)} does not map to the "
                                     f"robot domain{did_you_mean(pred, PREDICATES)}; mapped: "
                                     f"{', '.join(k for k, v in PREDICATES.items() if v)}", path=src.index)
                atom = Atom(PREDICATES[pred], tuple(a.lower() for a in (args or ())))
                if not self._fits(atom.pred, atom.args):
                    unfit.setdefault(atom, set()).add(sid)
                    continue
                out_atoms.add(atom)
            self.atom_sets[sid] = out_atoms
        self._unfit(unfit)

    def _unfit(self, unfit: dict[Atom, set[str]]) -> None:
        """Atoms whose arguments are not of the bklva predicate's types (``On(target, table)`` for a target
        that bklva types as an immovable receptacle) are left out, unless they change: then the dataset
        moves an object its bklva type says is fixed."""
        every = set(self.source.ids)
        for atom, where in sorted(unfit.items(), key=lambda kv: str(kv[0])):
            if atom.pred in ("on", "inside", "holding") and where != every:
                obj = atom.args[1] if atom.pred == "holding" else atom.args[0]
                raise BklvaError(f"{self.source.index}: {atom} holds in some states and not in others, so the "
                                 f"dataset moves {obj}, but its bklva type {self.types.get(obj)!r} is fixed "
                                 f"(immovable); give it a movable type, e.g. --type {obj}=block")
        views = {a: w for a, w in unfit.items() if a.pred in VIEW_PREDICATES}
        if views:
            shown = ", ".join(str(a) for a in sorted(views, key=str)[:4])
            self.notes.append(f"left out {len(views)} atoms of a view of an object bklva types as fixed (e.g. {shown}): "
                              f"bklva's views are of movable objects; a state they alone tell apart is the same "
                              f"state seen from another viewpoint")
        rest = {a: w for a, w in unfit.items() if a.pred not in VIEW_PREDICATES}
        if rest:
            shown = ", ".join(str(a) for a in sorted(rest, key=str)[:4])
            self.notes.append(f"left out {len(rest)} atoms whose arguments are not of the robot domain's types "
                              f"(e.g. {shown}): true in every state, about an object bklva types as fixed")

    def held(self) -> None:
        src, derived, viewed = self.source, [], []
        for sid in src.ids:
            holding = sorted(a.args[1] for a in self.atom_sets[sid] if a.pred == "holding" and a.args[0] == ROBOT)
            given = sorted(n.lower() for n in src.held.get(sid, []) if n != ROBOT)
            # A fixed object "in the hand" is in the hand camera's view: a view, not holding (it is in view).
            fixed = [n for n in given if self.domain.is_subtype(self.types.get(n, "movable"), "immovable")]
            if fixed:
                viewed.append(sid)
                given = [n for n in given if n not in fixed]
                src.visible[sid] = list(dict.fromkeys([*src.visible.get(sid, []), *fixed]))
            if given and given != holding:
                raise BklvaError(f"objects_in_hand: {given} but state {sid}'s atoms in the transition system say "
                                 f"{', '.join(f'Holding(robot, {h})' for h in holding) or 'the hand is empty'}",
                                 path=src.obs_where.get(sid))
            if holding and not given:
                derived.append(sid)
            self.held_by[sid] = holding
        if viewed:
            self.notes.append(f"objects_in_hand names a fixed object in {len(viewed)} states "
                              f"({', '.join(viewed[:6])}{', ...' if len(viewed) > 6 else ''}): a hand-camera view of "
                              f"it, not holding; it counts as in view")
        if derived:
            self.notes.append(f"objects_in_hand is empty where the atoms say Holding in {len(derived)} states "
                              f"({', '.join(derived[:6])}{', ...' if len(derived) > 6 else ''}): what is held "
                              f"is taken from the Holding atoms")

    def transitions(self) -> None:
        prop_atoms = frozenset(_parse(p) for p in self.props)
        untyped = []
        for sid, op, args, dst, where in self.source.transitions:
            if sid not in self.edges or dst not in self.edges:
                raise BklvaError(f"{where}: transition {sid!r} -> {dst!r} names a state not in 'observations'")
            if op not in OPERATORS:
                raise BklvaError(f"{where}: operator {op!r} does not map to the robot domain{did_you_mean(str(op), OPERATORS)}; "
                                 f"mapped: {', '.join(OPERATORS)}")
            name, keep = OPERATORS[op]
            if args is None:
                # The reference's graph.json names the operator alone: find the one call of it whose
                # precondition holds here and whose effects lead to the target state's atoms.
                call = self._resolve(name, sid, dst, where, op, prop_atoms)
            else:
                call = self._call_of(op, name, keep, args, sid, where)
            schema = self.domain.action(name)
            if not all(a in self.types and self.domain.is_subtype(self.types[a], t)
                       for a, (_, t) in zip(call, schema.params)):
                if name in VIEW_MOVES and sid != dst and self.atom_sets[sid] == self.atom_sets[dst]:
                    # The robot turned a camera to a fixed object (the reference's hand view of a
                    # drawer or box): in bklva's terms nothing changed but the viewpoint.
                    self.view_merges.append((sid, dst, f"{op}({', '.join(args or call)})"))
                    continue
                untyped.append(f"{op}({', '.join(args or call)})")
                continue
            key = (name, call)
            if self.edges[sid].get(key, dst) != dst:
                raise BklvaError(f"{where}: from state {sid!r}, {op}({', '.join(args or call)}) leads to {dst!r} but "
                                 f"another transition for the same bklva action leads to {self.edges[sid][key]!r}")
            self.edges[sid][key] = dst
        if untyped:
            self.notes.append(f"left out {len(untyped)} transitions whose arguments are not of the robot domain's "
                              f"parameter types (e.g. {', '.join(sorted(set(untyped))[:3])})")
        idle = [(sid, call) for sid, out in self.edges.items() for call, dst in out.items() if dst == sid and
                not precondition_holds(self.types, frozenset(self.atom_sets[sid]) | prop_atoms, call)]
        if idle:
            sid, (op, args) = idle[0]
            self.notes.append(f"{len(idle)} transitions go nowhere and their bklva precondition does not hold "
                              f"where they start (e.g. ({' '.join((op, *args))}) in state {sid}: the reference's "
                              f"moves to where the robot already is); kept, and 'bklva rise check' warns of "
                              f"each: the planner will not choose them")

    def _call_of(self, op: str, name: str, keep, args, sid: str, where: str) -> tuple[str, ...]:
        need = REFERENCE_ARITY.get(op, 2)
        if len(args) != need:
            raise BklvaError(f"{where}: {op}({', '.join(args)}) from state {sid!r}: {op} takes {need} arguments")
        call = tuple(args[i].lower() for i in keep)
        if name == "observecupcontent":
            under = sorted(a.args[1] for a in self.atom_sets[sid] if a.pred == "on" and a.args[0] == call[1])
            if not under:
                raise BklvaError(f"{where}: {op}({', '.join(args)}) from state {sid!r}: the cup stands on nothing "
                                 f"(no On atom), and bklva's ObserveCupContent names the surface")
            call = (*call, under[0])
        return call

    def _resolve(self, name: str, sid: str, dst: str, where: str, op: str, prop_atoms) -> tuple[str, ...]:
        here, there = frozenset(self.atom_sets[sid]) | prop_atoms, frozenset(self.atom_sets[dst]) | prop_atoms
        ground = _ground_actions(tuple(sorted(self.types.items())), _rigid_atoms(here))
        legal = [c for n, c in all_calls(self.types) if n == name and (n, c) in ground and applicable(ground[(n, c)], here)]
        exact = [c for c in legal if (here if ground[(name, c)].observe is not None else apply(ground[(name, c)], here))
                 == there]
        found = exact or legal
        if len(found) != 1:
            shown = ", ".join(str(Atom(name, c)) for c in found[:4]) or "none"
            raise BklvaError(f"{where}: transition {op!r} from state {sid!r} to {dst!r} names no arguments, and "
                             f"{'no' if not found else 'more than one'} call of {name} fits the two states' atoms "
                             f"({shown}); write it {op}(robot, ...)")
        return found[0]

    def cup_hints(self) -> str:
        """Cups typed from their names that the dataset never observes: bklva picks a cup only when it is
        known to be empty, so a dataset that moves them without looking cannot be solved with that type."""
        observed = {a.args[0] for atoms in self.atom_sets.values() for a in atoms if a.pred == "containerempty"}
        cups = sorted(n for n, t in self.types.items() if t == "cup" and n not in observed
                      and n.lower() not in self.given)
        if not cups:
            return ""
        return (f"{', '.join(cups)} {'is' if len(cups) == 1 else 'are'} typed cup from the name; bklva picks a cup "
                f"only when it is known to be empty, and this dataset never says whether it is; if the dataset "
                f"moves it regardless, give --type {cups[0]}=block")

    def merge_views(self, start: str) -> None:
        """States that only a view move onto a fixed object tells apart (``view_merges``) become one
        state: the first of them in the dataset's order (``start`` where it is one of them) keeps
        its id, takes the others' transitions, and their images as extra views."""
        ids = self.source.ids
        place = {sid: i for i, sid in enumerate(ids)}
        parent = {sid: sid for sid in ids}

        def find(x: str) -> str:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for a, b, _ in self.view_merges:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb, key=place.get)] = min(ra, rb, key=place.get)
        groups: dict[str, list[str]] = {}
        for sid in ids:
            groups.setdefault(find(sid), []).append(sid)
        rep = {}
        for root, group in groups.items():
            keep = start if start in group else group[0]
            rep.update({sid: keep for sid in group})
        merged = {rep[g[0]]: g for g in groups.values()}
        edges: dict[str, dict[tuple, str]] = {r: {} for r in merged}
        clashes = []
        for sid in sorted(ids, key=lambda x: (x != rep[x], place[x])):  # a kept state's own transitions first
            for key, dst in self.edges[sid].items():
                have = edges[rep[sid]].setdefault(key, rep[dst])
                if have != rep[dst]:
                    clashes.append(f"({' '.join((key[0], *key[1]))}) from {sid}")
        self.edges, self.members = edges, {r: [r, *(m for m in g if m != r)] for r, g in merged.items()}
        joined = sum(len(g) - 1 for g in merged.values())
        if joined:
            moves = sorted({m for _, _, m in self.view_merges})
            self.notes.append(f"{joined} states differ from another only by a view of a fixed object "
                              f"({', '.join(moves[:3])}{', ...' if len(moves) > 3 else ''}): each is kept as that "
                              f"state, its images as extra views (shown by a look at a position)")
        if clashes:
            self.notes.append(f"{len(clashes)} transitions of merged states lead elsewhere than the kept state's own "
                              f"(e.g. {clashes[0]}): the kept state's are used")

    def reachable(self, start: str) -> list[str]:
        """The states the kept transitions reach from ``start``, in the dataset's order (the others are
        left out, and said so: a transition left out can cut a state off)."""
        seen, queue = {start}, [start]
        while queue:
            for dst in self.edges[queue.pop()].values():
                if dst not in seen:
                    seen.add(dst)
                    queue.append(dst)
        cut = [sid for sid in self.source.ids if sid in self.edges and sid not in seen]
        if cut:
            self.notes.append(f"left out {len(cut)} states no kept transition reaches from {start} "
                              f"({', '.join(cut[:6])}{', ...' if len(cut) > 6 else ''})")
        return [sid for sid in self.source.ids if sid in seen]

    def state_docs(self, out: Path, kept: list[str]) -> list[dict]:
        src, docs = self.source, []
        for sid in kept:
            views = []
            for m in self.members.get(sid, [sid]):
                if src.convert_legacy_images is not None:
                    got = src.convert_legacy_images(src.folder, out, m)
                else:
                    got = [_copy_view(v if m == sid else replace(v, camera=f"{v.camera}-{_state_id(m)}"), out,
                                      _state_id(sid)) for v in src.views.get(m, [])]
                for v in got if m != sid else ():
                    # Another viewpoint of this state: shown by a look at a position, not every step.
                    v["camera"] = v["camera"] if v["camera"].endswith(f"-{_state_id(m)}") else \
                        f"{v['camera']}-{_state_id(m)}"
                    v["extra"] = True
                views += got
            docs.append({
                "id": _state_id(sid),
                "views": views,
                "visible": sorted({n.lower() for m in self.members.get(sid, [sid]) for n in src.visible.get(m, [])
                                   if n != ROBOT}),
                "held": self.held_by[sid],
                "atoms": sorted({str(a) for a in self.atom_sets[sid]} | set(self.props)),
                "transitions": [{"operator": op, "args": list(call), "success": True, "to": _state_id(dst)}
                                for (op, call), dst in self.edges[sid].items() if dst in set(kept)],
            })
        return docs


def _copy_view(view: ImageSource, out: Path, sid: str) -> dict:
    """One view of the published layout into ``out/states/<sid>/``: a JPEG or PNG is checked (every pixel
    decodes) and copied as it is; an ``.npy`` array becomes a PNG; depth stays float32 metres."""
    folder = out / "states" / sid
    folder.mkdir(parents=True, exist_ok=True)
    if view.rgb.suffix.lower() == ".npy":
        rgb = _rgb_array(view.rgb)
        rel = f"states/{sid}/{view.camera}.png"
        Image.fromarray(rgb).save(out / rel)
        shape = rgb.shape[:2]
    else:
        try:
            with Image.open(view.rgb) as im:
                im.load()
                shape = (im.height, im.width)
        except (OSError, ValueError, Image.DecompressionBombError) as e:
            raise BklvaError(f"{view.where}: the image does not decode: {e}", path=str(view.rgb)) from None
        rel = f"states/{sid}/{view.camera}{view.rgb.suffix.lower()}"
        shutil.copyfile(view.rgb, out / rel)
    entry: dict = {"camera": view.camera, "rgb": rel}
    if view.depth is not None:
        depth = _depth_array(view.depth, shape)
        entry["depth"] = f"states/{sid}/{view.camera}.depth.npy"
        np.save(out / entry["depth"], depth, allow_pickle=False)
    return entry


def _parse(text: str) -> Atom:
    parts = text.strip("()").split()
    return Atom(parts[0], tuple(parts[1:]))


def _state_id(sid: str) -> str:
    return f"s{sid}" if sid[:1].isdigit() else sid


_SAFE_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,99}")


def _safe_id(sid: str, where: str) -> str:
    """A state id names a folder of the output: letters, digits and ``. _ -`` only."""
    if not _SAFE_ID.fullmatch(sid):
        raise BklvaError(f"state id {_short(sid)} is not letters, digits and . _ - (it names a folder)", path=where)
    return sid


def _type_from_name(name: str, types: list[str]) -> str | None:
    """``cup1`` and ``red_cup`` are cups: the name without trailing digits, or its last ``_`` word."""
    stem = re.sub(r"[_\-]*\d+$", "", name.lower())
    if stem in types:
        return stem
    last = re.split(r"[_\-]", stem)[-1]
    return last if last in types else None


def _short(value, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _read_json(path: Path):
    if not path.exists():
        raise BklvaError("no such file (a reference dataset folder holds transition_system.yaml and state_info/, "
                         "or graph.json and images/)", path=str(path))
    text = read_bytes(path, path.name, max_bytes=MAX_DATASET_BYTES)
    try:
        return json.loads(text.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise BklvaError(f"not UTF-8 text (byte {e.start})", path=str(path)) from None
    except RecursionError:
        raise BklvaError("nested too deeply", path=str(path)) from None
    except json.JSONDecodeError as e:
        raise BklvaError(f"malformed JSON: {e.msg} (column {e.colno})", path=str(path), line=e.lineno) from None


def _load_array(path: Path):
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise BklvaError(f"not a NumPy array file: {_short(str(e), 160)}", path=str(path)) from None


def _rgb_array(path: Path) -> np.ndarray:
    """An (H, W, 3|4) array of uint8, or of floats in [0, 1], as uint8 RGB."""
    rgb = _load_array(path)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or min(rgb.shape[:2]) < 1 or rgb.dtype.kind not in "uif":
        raise BklvaError(f"an RGB image must be a numeric (H, W, 3) array, found {rgb.shape} {rgb.dtype}",
                         path=str(path))
    if rgb.dtype.kind == "f":
        rgb = np.clip(np.nan_to_num(rgb) * 255.0 + 0.5, 0, 255)
    return np.ascontiguousarray(np.clip(rgb[..., :3], 0, 255), dtype=np.uint8)


def _depth_array(path: Path, shape: tuple[int, int]) -> np.ndarray:
    depth = _load_array(path)
    if depth.dtype.kind not in "uif":
        raise BklvaError(f"depth must be numbers (metres), found {depth.dtype}", path=str(path))
    depth = depth.astype(np.float32)
    depth = depth.reshape(depth.shape[:2]) if depth.ndim == 3 and depth.shape[2] == 1 else depth
    if depth.shape != tuple(shape):
        raise BklvaError(f"depth is {depth.shape} but the image is {tuple(shape)}", path=str(path))
    return depth


def _convert_images(src: Path, out: Path, sid: str) -> list[dict]:
    """``images/<sid>/rgb.npy`` (and ``depth.npy``) -> a PNG and a float32 depth array in ``out``."""
    folder = src / "images" / sid
    rgb_path = folder / "rgb.npy"
    if not rgb_path.is_file():
        return []
    rgb = _rgb_array(rgb_path)
    rel = f"states/{_state_id(sid)}/rgb.png"
    (out / rel).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(out / rel)
    view: dict = {"camera": "hand", "rgb": rel}
    depth_path = folder / "depth.npy"
    if depth_path.is_file():
        view["depth"] = f"states/{_state_id(sid)}/depth.npy"
        np.save(out / view["depth"], _depth_array(depth_path, rgb.shape[:2]), allow_pickle=False)
    return [view]
