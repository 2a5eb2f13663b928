"""Write a generated task's state graph as a RISE dataset."""

from __future__ import annotations

import io
import json
import shutil
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from PIL import Image

from bklva.envs.render import RenderedView
from bklva.envs.render import Renderer
from bklva.envs.rise.dataset import FAILED, FORMAT, INDEX, VERSION, dumps_index
from bklva.envs.robot import EnvConfig, next_view, world_task
from bklva.tasks.scene import Viewpoint
from bklva.errors import BklvaError
from bklva.limits import check_value
from bklva.outputs import write_atomic
from bklva.pddl.ground import applicable, apply
from bklva.pddl.model import Atom
from bklva.tasks import make_world
from bklva.tasks import task_spec
from bklva.tasks.predicates import LOOK_SCHEMAS
from bklva.tasks.world import scene_state

EXPORT_ENTRIES = (INDEX, "states", "images")  # what an export writes; --overwrite deletes nothing else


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
    depth: bool = False,
    min_pixels: int = EnvConfig.min_pixels,
    extra_views: int = 1,
    overwrite: bool = False,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Write a generated task's state graph as a RISE dataset; returns the path of ``rise.json``.

    States are (true atoms, viewpoint) pairs, explored breadth-first from the initial
    state over every ground action, the first ``max_states`` of them, plus every state
    along ``trajectories`` (action sequences from the initial state; each is followed
    until an action is unknown or illegal). A failing action's transition leads back to
    the same state. A legal action whose successor was not explored has no transition
    (``log`` is told when that happens, and the size about to be written, before writing).
    ``images=False`` writes no views; ``depth=True`` adds depth and segmentation arrays
    (about 20 times the size of the images). States that look alike share one image file.
    ``extra_views`` more images per state come from other viewpoints of the same state (marked
    ``extra``: the ordinary observation leaves them out, a look at a position shows them): the
    robot stood back to frame the whole scene, the hand camera above each fixed object, the
    body turned to each fixed object (``_extra_viewpoints``), those that differ from the state's
    own viewpoint, in that order. 0 writes the views of the state's viewpoint alone.
    """
    say = log or (lambda msg: None)
    if max_states < 1:
        raise BklvaError(f"max_states must be at least 1, found {max_states}")
    check_value("extra_views", extra_views, "extra_views")
    folder = Path(folder)
    world = make_world(task, seed, sizes)
    _check_target(folder, overwrite)
    g = world_task(world)
    # Sorted, because grounding may visit objects in set order; the ids must not depend on it.
    # The looks at visual facts stay in the state they start from: the dataset needs no transitions for them.
    actions = sorted((a for a in g.actions if a.schema not in LOOK_SCHEMAS), key=lambda a: a.name)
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
    cut = sum(1 for key in order for ga in actions
              if (nxt := successor(key, ga)) is not None and nxt not in index)
    if cut:
        say(f"warning: stopped at {len(order)} states (max_states {max_states}); {cut} legal transitions lead to "
            f"states not exported and are left out, so an agent that tries them fails there "
            f"(raise --max-states for the whole graph)")

    scenes = [scene_state(world, atoms, view) for atoms, view in order]
    transitions_of: dict[str, list[dict]] = {}
    for sid, key in zip(ids, order):
        transitions_of[sid] = out = []
        for ga in actions:
            if not applicable(ga, key[0]):
                out.append({"operator": ga.schema, "args": list(ga.args), "success": False, "to": sid, "reason": FAILED})
                continue
            nxt = successor(key, ga)
            if nxt in index:
                out.append({"operator": ga.schema, "args": list(ga.args), "success": True, "to": ids[index[nxt]]})
    # The index is mostly atoms and transitions: their size is known before anything is rendered.
    index_bytes = len(dumps_index([{"id": sid, "atoms": sorted(str(a) for a in key[0]), "transitions": transitions_of[sid],
                                    "viewpoint": {"mode": key[1].mode, "target": key[1].target}}
                                   for sid, key in zip(ids, order)])) + 60 * len(order)
    renderer = None
    if images:
        try:
            renderer = Renderer(width, height)
        except ImportError as e:
            raise BklvaError(f"cannot render the views ({e}); export with images=False for a dataset without images") from e
    try:
        rendered: dict[tuple, tuple[list[dict], set[str]]] = {}  # many states look alike: one file each
        extra_rendered: dict[tuple, dict] = {}  # the same for the extra views
        if renderer is not None:
            _announce(say, renderer, world, scenes, order, folder, depth, extra_views, index_bytes)
        else:
            say(f"writing {len(order)} states without images to {folder}: about {_human(index_bytes)} of index")
        _clear(folder, overwrite)
        states = []
        for sid, key, scene in zip(ids, order, scenes):
            atoms, view = key
            views: list[dict] = []
            if renderer is not None:
                rkey = (scene, view)
                if rkey not in rendered:
                    frames = renderer.render(scene, view)
                    visible: set[str] = set()
                    written = []
                    for cam in frames:
                        # Labels with ':' are parts (a cup's content), not objects.
                        visible |= {n for n in cam.visible_objects(min_pixels) if ":" not in n}
                        written.append(_write_view(folder, f"v{len(rendered):0{digits}d}", cam, depth))
                    rendered[rkey] = (written, visible)
                views, visible = rendered[rkey]
                visible = set(visible)  # what the ordinary views show: the extra ones add no objects
                views = views + _extra_views(renderer, world, atoms, view, extra_views, folder, digits, depth,
                                             extra_rendered)
            else:
                visible = {b.name for b in scene.bodies if b.visible}
            held = [scene.held] if scene.held else []
            visible |= set(held)
            transitions = transitions_of[sid]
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
    write_atomic(path, dumps_index(doc) + "\n", "the RISE index", follow_symlinks=False)
    return path


def _announce(say: Callable[[str], None], renderer: Renderer, world, scenes: list, order: list, folder: Path,
              depth: bool, extra_views: int, index_bytes: int) -> None:
    """Say how much an export with images is about to write, estimated from the first state's views."""
    distinct = len({(scene, view) for scene, (_, view) in zip(scenes, order)})
    first = renderer.render(scenes[0], order[0][1])
    per_render = sum(_encoded_size(cam, depth) for cam in first)
    n_extra = len(_extra_viewpoints(world, order[0][1], extra_views))
    entries = [_view_entry("v0000", cam, depth) for cam in first]
    entries += [{**_view_entry("x0000", first[0], depth), "extra": True}] * n_extra
    index_bytes += len(order) * len(dumps_index(entries, "   "))
    # Extra views are shared by states whose bodies stand alike (as ``_extra_views`` writes them).
    extra_files = len({(scene_state(world, atoms, vp), vp, name) for atoms, view in order
                       for name, vp, _ in _extra_viewpoints(world, view, extra_views)})
    images_bytes = per_render * distinct + per_render // len(first) * extra_files
    extras = f" and {n_extra} extra view{'s' if n_extra > 1 else ''}" if n_extra else ""
    say(f"writing {len(order)} states with {distinct} distinct views of {len(first)} cameras{extras} to "
        f"{folder}: about {_human(images_bytes)} of images{' and depth' if depth else ''} "
        f"(estimated from the first view) and {_human(index_bytes)} of index")


def _extra_viewpoints(world, view: Viewpoint, n: int) -> list[tuple[str, Viewpoint, int]]:
    """The first ``n`` other viewpoints of a state seen from ``view``: (camera name, viewpoint, which
    of the renderer's frames to keep, 0 body 1 hand). As the simulator's looks do, the robot
    stands back or turns; every image from a new place, so that a look at a position in the
    dataset brings images the state's own views do not hold."""
    if n == 0:
        return []
    anchors = sorted(world.anchors)
    candidates = [("overview", Viewpoint("body", None), 0)]
    candidates += [(f"above-{a}", Viewpoint("hand_top", a), 1) for a in anchors]
    candidates += [(f"facing-{a}", Viewpoint("body", a), 0) for a in anchors]
    return [c for c in candidates if c[1] != view][:n]  # the state's own viewpoint gives its own views


def _extra_views(renderer: Renderer, world, atoms: frozenset[Atom], view: Viewpoint, n: int, folder: Path,
                 digits: int, depth: bool, done: dict[tuple, dict]) -> list[dict]:
    """The index entries of a state's extra views (marked ``extra``), each rendered and written once
    per scene and viewpoint."""
    out = []
    for name, vp, frame in _extra_viewpoints(world, view, n):
        scene = scene_state(world, atoms, vp)
        key = (scene, vp, name)
        if key not in done:
            cam = replace(renderer.render(scene, vp)[frame], name=name)
            done[key] = {**_write_view(folder, f"x{len(done):0{digits}d}", cam, depth), "extra": True}
        out.append(done[key])
    return out


def _goal_pddl(task: str) -> str:
    return task_spec(task).goal_pddl


def _human(n: int) -> str:
    for unit in ("bytes", "KB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"


def _encoded_size(cam: RenderedView, depth: bool) -> int:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(cam.rgb, dtype=np.uint8), "RGB").save(buf, format="PNG")
    size = buf.tell()
    if depth:
        size += cam.depth.size * 4 + cam.segmentation.size * 4 + 256  # float32 and int32 arrays, headers
    return size


def _check_target(folder: Path, overwrite: bool) -> None:
    """Everything that could stop an export is checked here, before anything is deleted."""
    if folder.is_symlink() and not folder.is_dir():
        raise BklvaError(f"{folder} is a link to nothing; give a folder")
    if folder.exists() and not folder.is_dir():
        raise BklvaError(f"{folder} exists and is not a folder")
    if not folder.is_dir() or not any(folder.iterdir()):
        return
    if not overwrite:
        raise BklvaError(f"{folder} is not empty; give --overwrite (overwrite=True in Python) to replace "
                         f"a RISE export there")
    index = folder / INDEX
    if not index.is_file() or index.is_symlink():
        # Never delete a folder that does not look like a previous export.
        raise BklvaError(f"{folder} is not empty and holds no {INDEX} of its own; refusing to overwrite it")
    try:
        doc = json.loads(index.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        doc = None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise BklvaError(f"{index} is not a RISE index (no \"format\": \"rise\"); refusing to overwrite {folder}")
    others = sorted(p.name for p in folder.iterdir() if p.name not in EXPORT_ENTRIES)
    if others:
        raise BklvaError(f"{folder} holds more than an export ({', '.join(others[:5])}); refusing to overwrite it")
    for name in EXPORT_ENTRIES[1:]:
        p = folder / name
        if p.is_symlink():
            raise BklvaError(f"{p} is a link; refusing to delete through it")
        if p.exists() and not p.is_dir():
            raise BklvaError(f"{p} is not a folder; refusing to overwrite {folder}")


def _clear(folder: Path, overwrite: bool) -> None:
    """Remove an earlier export (already checked by ``_check_target``) and make the folder."""
    if overwrite and folder.is_dir():
        (folder / INDEX).unlink(missing_ok=True)
        for name in EXPORT_ENTRIES[1:]:
            if (folder / name).is_dir():
                shutil.rmtree(folder / name)
    folder.mkdir(parents=True, exist_ok=True)


def _view_entry(stem: str, cam: RenderedView, depth: bool) -> dict:
    """The index entry of one view (its files named after ``stem``)."""
    rel = PurePosixPath("images")
    view: dict[str, Any] = {"camera": cam.name, "rgb": str(rel / f"{stem}-{cam.name}.png")}
    if depth:
        view["depth"] = str(rel / f"{stem}-{cam.name}.depth.npy")
        view["segmentation"] = str(rel / f"{stem}-{cam.name}.seg.npy")
        view["labels"] = list(cam.labels)
    view["intrinsics"] = np.asarray(cam.intrinsics, dtype=float).tolist()
    view["pose"] = np.asarray(cam.pose, dtype=float).tolist()
    return view


def _write_view(folder: Path, stem: str, cam: RenderedView, depth: bool) -> dict:
    view = _view_entry(stem, cam, depth)
    (folder / view["rgb"]).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(cam.rgb, dtype=np.uint8), "RGB").save(folder / view["rgb"])
    if depth:
        np.save(folder / view["depth"], np.asarray(cam.depth, dtype=np.float32), allow_pickle=False)
        np.save(folder / view["segmentation"], np.asarray(cam.segmentation, dtype=np.int32), allow_pickle=False)
    return view
