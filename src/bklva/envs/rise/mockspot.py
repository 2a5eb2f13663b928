"""Reading the reference implementation's datasets as it publishes them (``mock_env_data/<Env>/``).

The layout, as the reference's mock Spot environment writes it::

    SRC/transition_system.yaml      objects, states (atoms, fluent_atoms), transitions, metadata, ...
    SRC/state_info/<sid>/state_metadata.yaml   gripper_open, objects_in_view, objects_in_hand,
                                               atom_dict, non_vlm_atom_dict
    SRC/state_info/<sid>/image_metadata.yaml   per view: camera_name, rgb_path, depth_path, image_rot
    SRC/state_info/<sid>/<view>_rgb.jpg        (or .png, or a .npy array) one per view; depth .npy

``transition_system.yaml``::

    objects:     {<name>: {type: container, parent_type: movable_object}, ...}
    states:      {'<sid>': {atoms: ["On(cup:container, table:immovable_object)", ...], fluent_atoms: [...]}}
    transitions: [{source: '<sid>', operator: {name: PickObjectFromTop, objects: [robot, cup, table]},
                   target: '<sid>'}, ...]
    metadata:    {fluent_predicates: [...], predicate_types: {...}}     (informational)
    state_mapping: {state_to_canonical: {...}, ...}                      (informational)
    optimal_path: [...]                                                  (optional: its length is reported)

``read_mock_env`` reads it into a ``Source`` (the same shape ``reference.py`` reads the older
``graph.json`` layout into), checking every file's shape: a mismatch is one ``BklvaError``
naming the file and the key (``state_info/3/state_metadata.yaml: objects_in_view[2]: ...``).
Every file is read through ``bklva.outputs.read_yaml`` (size, alias and depth limits). A transition
listed twice (the reference's files repeat theirs) is kept once.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bklva.errors import BklvaError, did_you_mean
from bklva.outputs import MAX_DATASET_BYTES, read_yaml

TS_FILE = "transition_system.yaml"
STATE_META = "state_metadata.yaml"
IMAGE_META = "image_metadata.yaml"
TS_KEYS = ("objects", "states", "transitions", "metadata", "state_mapping", "optimal_path")
STATE_KEYS = ("gripper_open", "objects_in_view", "objects_in_hand", "atom_dict", "non_vlm_atom_dict")
VIEW_KEYS = ("camera_name", "rgb_path", "depth_path", "image_rot")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".npy")
# A state id and a view name become parts of file paths: nothing that could climb out or hide.
_SAFE_PART = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,99}")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]{0,99}")


@dataclass
class ImageSource:
    """One view of a state: where its image (and depth) are in the reference folder."""

    camera: str
    rgb: Path
    depth: Path | None
    where: str  # the file and key that named it, for messages


@dataclass
class Source:
    """A reference dataset, read: what ``reference.convert`` maps to a bklva RISE dataset."""

    folder: Path
    index: str  # the file atoms and transitions come from (named in messages)
    ids: list[str]
    ref_types: dict[str, str | None]  # object name -> the reference's type
    atoms: dict[str, list[str]]  # state -> atom texts ("On(cup:container, table:immovable_object)")
    visible: dict[str, list[str]]
    held: dict[str, list[str]]  # state -> objects_in_hand (may be empty where the atoms say Holding)
    obs_where: dict[str, str]  # state -> the file its observation came from
    transitions: list[tuple[str, str, tuple[str, ...] | None, str, str]]  # src, operator, args, dst, where
    views: dict[str, list[ImageSource]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    optimal_path: int | None = None
    convert_legacy_images: Callable | None = None  # graph.json's images/<sid>/rgb.npy


def is_mock_env(folder: Path) -> bool:
    return (folder / TS_FILE).is_file()


def read_mock_env(src: Path) -> Source:
    """Read ``src`` in the reference's published layout (see the module docstring)."""
    ts_path = src / TS_FILE
    doc = read_yaml(ts_path, f"the reference's {TS_FILE}", max_bytes=MAX_DATASET_BYTES)
    where = str(ts_path)
    if not isinstance(doc, dict):
        raise BklvaError(f"the top level must be a mapping with {', '.join(TS_KEYS[:3])}", path=where)
    notes = [f"{TS_FILE}: key {k!r} ignored (not part of the reference's layout bklva reads)"
             for k in map(str, doc) if k not in TS_KEYS]
    for key, kind in (("objects", dict), ("states", dict), ("transitions", list)):
        if not isinstance(doc.get(key), kind):
            raise BklvaError(f"{key}: must be a {'mapping' if kind is dict else 'list'}, got "
                             f"{type(doc.get(key)).__name__}", path=where)
    for key in ("metadata", "state_mapping"):
        if doc.get(key) is not None and not isinstance(doc[key], dict):
            raise BklvaError(f"{key}: must be a mapping, got {type(doc[key]).__name__}", path=where)
    ref_types = _objects(doc["objects"], where)
    ids, atoms = _states(doc["states"], ref_types, where, notes)
    transitions = _transitions(doc["transitions"], set(ids), where, notes)
    canonical = _canonical(doc.get("state_mapping"), where)
    source = Source(src, where, ids, ref_types, atoms, {}, {}, {}, transitions, notes=notes,
                    optimal_path=_optimal_path(doc.get("optimal_path"), set(ids), where))
    for sid in ids:
        _state_info(source, sid, canonical.get(sid))
    return source


def _objects(raw: dict, where: str) -> dict[str, str | None]:
    out = {}
    for name, spec in raw.items():
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise BklvaError(f"objects: {_short(name)} is not an object name (letters, digits, _ and -)", path=where)
        if not isinstance(spec, dict) or not isinstance(spec.get("type"), str):
            raise BklvaError(f"objects.{name}: must be a mapping with 'type' (and 'parent_type')", path=where)
        out[name] = spec["type"]
    return out


def _states(raw: dict, objects: dict, where: str, notes: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    ids, atoms, unlisted = [], {}, 0
    for key, state in raw.items():
        sid = _state_id(key, f"states: key {_short(key)}", where)
        if not isinstance(state, dict) or not isinstance(state.get("atoms"), list):
            raise BklvaError(f"states.{sid}: must be a mapping with a list 'atoms'", path=where)
        unknown = [k for k in state if k not in ("atoms", "fluent_atoms")]
        if unknown:
            raise BklvaError(f"states.{sid}: unknown key {_short(unknown[0])}; expected atoms, fluent_atoms", path=where)
        texts = state["atoms"]
        for i, text in enumerate(texts):
            if not isinstance(text, str):
                raise BklvaError(f"states.{sid}.atoms[{i}]: must be a string like On(cup:container, "
                                 f"table:immovable_object), got {_short(text)}", path=where)
        fluent = state.get("fluent_atoms") or []
        if not isinstance(fluent, list) or not all(isinstance(t, str) for t in fluent):
            raise BklvaError(f"states.{sid}.fluent_atoms: must be a list of atom strings", path=where)
        unlisted += len(set(fluent) - set(texts))
        if sid in atoms:
            raise BklvaError(f"states: state {sid!r} is listed twice", path=where)
        ids.append(sid)
        atoms[sid] = list(texts)
    if not ids:
        raise BklvaError("states: the dataset has no states", path=where)
    if unlisted:
        notes.append(f"{TS_FILE}: {unlisted} fluent_atoms not among their state's atoms (the atoms are used)")
    return ids, atoms


def _transitions(raw: list, ids: set[str], where: str, notes: list[str]) -> list:
    out, seen, repeated = [], {}, 0
    for i, t in enumerate(raw):
        key = f"transitions[{i}]"
        if not isinstance(t, dict) or set(t) - {"source", "operator", "target"}:
            extra = sorted(map(str, set(t) - {"source", "operator", "target"})) if isinstance(t, dict) else []
            raise BklvaError(f"{key}: must be a mapping of source, operator {{name, objects}}, target"
                             + (f"; unknown key {_short(extra[0])}" if extra else ""), path=where)
        src = _state_id(t.get("source"), f"{key}.source", where)
        dst = _state_id(t.get("target"), f"{key}.target", where)
        for k, sid in (("source", src), ("target", dst)):
            if sid not in ids:
                raise BklvaError(f"{key}.{k}: state {sid!r} is not in 'states'{did_you_mean(sid, ids)}", path=where)
        op = t.get("operator")
        if not isinstance(op, dict) or not isinstance(op.get("name"), str) or not isinstance(op.get("objects"), list):
            raise BklvaError(f"{key}.operator: must be a mapping with 'name' and a list 'objects'", path=where)
        args = tuple(str(a).split(":")[0].strip() for a in op["objects"])
        if not all(_NAME.fullmatch(a) for a in args):
            raise BklvaError(f"{key}.operator.objects: {_short(op['objects'])} are not object names", path=where)
        action = (src, op["name"], args)
        if action in seen:
            if seen[action] != dst:
                raise BklvaError(f"{key}: {op['name']}({', '.join(args)}) from {src!r} leads to {dst!r}, but an "
                                 f"earlier transition of the same action leads to {seen[action]!r}", path=where)
            repeated += 1
            continue
        seen[action] = dst
        out.append((src, op["name"], args, dst, f"{where}: {key}"))
    if repeated:
        notes.append(f"{TS_FILE}: {repeated} transitions listed more than once, kept once")
    return out


def _canonical(mapping, where: str) -> dict[str, str]:
    raw = (mapping or {}).get("state_to_canonical") or {}
    if not isinstance(raw, dict):
        raise BklvaError("state_mapping.state_to_canonical: must be a mapping of state id to state id", path=where)
    return {str(k): str(v) for k, v in raw.items()}


def _optimal_path(raw, ids: set[str], where: str) -> int | None:
    if raw is None:
        return None
    if not isinstance(raw, list):
        raise BklvaError(f"optimal_path: must be a list, got {type(raw).__name__}", path=where)
    for i, step in enumerate(raw):
        named = [step.get(k) for k in ("source", "target")] if isinstance(step, dict) else \
            [step] if isinstance(step, (str, int)) and not isinstance(step, bool) else None
        if named is None:
            raise BklvaError(f"optimal_path[{i}]: must be a state id or a transition (source, operator, target)",
                             path=where)
        for sid in named:
            if sid is not None and str(sid) not in ids:
                raise BklvaError(f"optimal_path[{i}]: state {str(sid)!r} is not in 'states'", path=where)
    # A list of transitions is that many steps; a list of states one fewer.
    return len(raw) if raw and isinstance(raw[0], dict) else max(len(raw) - 1, 0)


def _state_info(source: Source, sid: str, canonical: str | None) -> None:
    folder = source.folder / "state_info" / sid
    if not folder.is_dir() and canonical is not None and (source.folder / "state_info" / canonical).is_dir():
        source.notes.append(f"state {sid}: no state_info/{sid}/, its canonical state {canonical}'s is used "
                            f"(state_mapping.state_to_canonical)")
        folder = source.folder / "state_info" / canonical
    meta_path = folder / STATE_META
    where = str(meta_path)
    meta = read_yaml(meta_path, f"state {sid}'s {STATE_META}", max_bytes=16 * 1024 * 1024)
    if not isinstance(meta, dict):
        raise BklvaError(f"must be a mapping with {', '.join(STATE_KEYS)}", path=where)
    unknown = [str(k) for k in meta if k not in STATE_KEYS]
    if unknown:
        raise BklvaError(f"unknown key {_short(unknown[0])}{did_you_mean(unknown[0], STATE_KEYS)}; expected "
                         f"{', '.join(STATE_KEYS)}", path=where)
    if "gripper_open" in meta and not isinstance(meta["gripper_open"], bool):
        raise BklvaError(f"gripper_open: must be true or false, got {_short(meta['gripper_open'])}", path=where)
    lists = {}
    for key in ("objects_in_view", "objects_in_hand"):
        value = meta.get(key) or []
        if not isinstance(value, list):
            raise BklvaError(f"{key}: must be a list of object names, got {_short(value)}", path=where)
        for i, name in enumerate(value):
            if not isinstance(name, str) or name != "robot" and name not in source.ref_types:
                raise BklvaError(f"{key}[{i}]: {_short(name)} is not an object of {TS_FILE}"
                                 f"{did_you_mean(str(name), source.ref_types)}", path=where)
        lists[key] = [str(n) for n in value]
    for key in ("atom_dict", "non_vlm_atom_dict"):
        value = meta.get(key)
        if value is not None and not (isinstance(value, dict) and all(
                isinstance(k, str) and isinstance(v, bool) for k, v in value.items())):
            raise BklvaError(f"{key}: must map atom texts like On(cup,table) to true or false", path=where)
        _compare_truth(source, sid, value or {}, f"{meta_path.relative_to(source.folder)}: {key}")
    source.visible[sid] = lists["objects_in_view"]
    source.held[sid] = lists["objects_in_hand"]
    source.obs_where[sid] = where
    source.views[sid] = _views(source, sid, folder)


def _compare_truth(source: Source, sid: str, truth: dict[str, bool], where: str) -> None:
    """Note where a state's atom_dict disagrees with its atoms (the atoms are used: they are what the
    reference's planner and transitions were built on)."""
    stated = {_plain(t) for t in source.atoms[sid]}
    wrong = [k for k, v in truth.items() if v != (_plain(k) in stated)]
    if wrong:
        source.notes.append(f"{where}: {len(wrong)} of {len(truth)} entries disagree with state {sid}'s atoms "
                            f"in {TS_FILE} (e.g. {wrong[0]}: {truth[wrong[0]]}); the atoms are used")


def _plain(text: str) -> str:
    """``"On(cup:container, table:immovable_object)"`` and ``"On(cup,table)"`` -> ``"On(cup,table)"``."""
    name, _, rest = text.partition("(")
    args = [a.split(":")[0].strip() for a in rest.rstrip(") ").split(",") if a.strip()]
    return f"{name.strip()}({','.join(args)})"


def _views(source: Source, sid: str, folder: Path) -> list[ImageSource]:
    meta_path = folder / IMAGE_META
    if not meta_path.exists():
        found = sorted(p for p in folder.glob("*_rgb.*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if found:
            source.notes.append(f"state {sid}: no {IMAGE_META}; its {len(found)} *_rgb images are used")
        return [ImageSource(p.name[:-len("_rgb" + p.suffix)], p, None, str(p)) for p in found]
    where = str(meta_path)
    meta = read_yaml(meta_path, f"state {sid}'s {IMAGE_META}", max_bytes=1024 * 1024)
    if meta is None:
        return []
    if not isinstance(meta, dict):
        raise BklvaError("must map each view's name to camera_name, rgb_path, depth_path, image_rot", path=where)
    out = []
    for view, spec in meta.items():
        if not isinstance(view, str) or not _SAFE_PART.fullmatch(view):
            raise BklvaError(f"view {_short(view)}: a view name is letters, digits and . _ -", path=where)
        if not isinstance(spec, dict) or set(spec) - set(VIEW_KEYS):
            extra = sorted(map(str, set(spec) - set(VIEW_KEYS))) if isinstance(spec, dict) else []
            raise BklvaError(f"{view}: must be a mapping of {', '.join(VIEW_KEYS)}"
                             + (f"; unknown key {_short(extra[0])}" if extra else ""), path=where)
        rgb = _inside(folder, spec.get("rgb_path"), f"{view}.rgb_path", where, required=True)
        depth = _inside(folder, spec.get("depth_path"), f"{view}.depth_path", where, required=False)
        if spec.get("image_rot") not in (None, 0, 0.0):
            source.notes.append(f"state {sid}: {view}.image_rot {spec['image_rot']!r} is kept as the image is "
                                f"(bklva does not rotate views)")
        out.append(ImageSource(view, rgb, depth, f"{where}: {view}"))
    return out


def _inside(folder: Path, rel, key: str, where: str, *, required: bool) -> Path | None:
    if rel is None and not required:
        return None
    if not isinstance(rel, str) or not rel:
        raise BklvaError(f"{key}: must be a file name in the state's folder, got {_short(rel)}", path=where)
    p = folder / rel
    if Path(rel).is_absolute() or ".." in Path(rel).parts or p.is_symlink() or folder.resolve() not in \
            p.resolve().parents:
        raise BklvaError(f"{key}: {rel!r} is not inside the state's folder", path=where)
    if not p.is_file():
        raise BklvaError(f"{key}: {rel!r} does not exist", path=where)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise BklvaError(f"{key}: {rel!r} is not an image bklva reads ({', '.join(IMAGE_SUFFIXES)})", path=where)
    return p


def _state_id(value, key: str, where: str) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise BklvaError(f"{key}: a state id is a string or a number, got {_short(value)}", path=where)
    sid = str(value)
    if not _SAFE_PART.fullmatch(sid):
        raise BklvaError(f"{key}: state id {_short(sid)} is not letters, digits and . _ - (it names a folder)",
                         path=where)
    return sid


def _short(value, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."
