"""Draw a ``SceneState`` with PyBullet's CPU renderer (TinyRenderer).

``Renderer.render(state, viewpoint)`` returns the robot's two views, ``"body"``
and ``"hand"``, as ``RenderedView``s: the camera's frame (image, metric depth,
intrinsics, camera-to-world pose: ``.frame``, what the agent gets) and the
simulator's segmentation of it (``.masks``, the oracle channel's). Each body is
built from a few boxes and cylinders on a floor; a filled cup's content is a
separate segment, ``"<cup>:content"``, that only a view from above can see - and
a view's labels name only what it shows (``bklva.observation.shown_labels``), so
no label of a side view says which cups are full.

PyBullet is imported when the first ``Renderer`` is made, not when this module is.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from bklva.observation import CameraFrame, Masks, shown_labels
from bklva.tasks.scene import Body, SceneState, Viewpoint

BODY_CAMERA_HEIGHT = 0.8
HAND_DISTANCE = 0.35  # hand camera to target, modes "hand" and "hand_top"
HAND_PITCH = math.radians(45.0)  # how far below horizontal the "hand" view looks
HAND_REST_HEIGHT = 0.5  # hand camera height in mode "body"
HELD_AHEAD = 0.15  # a held body's centre, in front of the hand camera
HELD_BELOW = 0.04  # ... and this far below the optical axis
NEAR, FAR = 0.02, 20.0
CONTENT_SUFFIX = ":content"

CUP_SEGMENTS = 12
CUP_OPENING = 0.4  # radius of the bore through the cup's lid, as a fraction of its outer radius ...
CUP_MAX_OPENING = 0.02  # ... and at most this, metres
CUP_FILL = 0.6  # content level, as a fraction of the cup's height, where the lid above hides it
CUP_HIDE_MARGIN = 1.3  # safety factor on the bore length that hides the content from the "hand" view
CONTENT_THICKNESS = 0.004
CONTENT_GAP = 0.001  # between the content's top and the lid

FLOOR_COLOR = (0.78, 0.76, 0.72)
FLOOR_HALF = 30.0
LIGHT_DIRECTION = (1.0, -2.0, 4.0)  # from above, behind the robot's right shoulder
_MAX_SHAPES = 16


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One rendered view: what the camera gives and the simulator's segmentation of it.

    ``segmentation`` holds, per pixel, an index into ``labels`` (``labels[0]`` is the
    background, ``""``; a label with no pixel in this view is ``""`` too).
    """

    name: str
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32
    segmentation: np.ndarray  # (H, W) int32
    labels: tuple[str, ...]
    intrinsics: np.ndarray  # (3, 3) float64
    pose: np.ndarray  # (4, 4) float64

    @property
    def frame(self) -> CameraFrame:
        return CameraFrame(self.name, self.rgb, self.depth, self.intrinsics, self.pose)

    @property
    def masks(self) -> Masks:
        return Masks(self.name, self.segmentation, self.labels)

    def visible_objects(self, min_pixels: int = 20) -> frozenset[str]:
        """Objects covering at least ``min_pixels`` pixels of this view."""
        return self.masks.visible_objects(min_pixels)


@dataclass(frozen=True)
class _Part:
    """One primitive of a body, placed relative to the body's bottom-face centre."""

    shape: str  # "box" (dims = half extents) or "cylinder" (dims = radius, length)
    dims: tuple[float, ...]
    pos: tuple[float, float, float]
    yaw: float = 0.0
    shade: float = 1.0  # multiplies the body's colour, to set details apart


@dataclass(frozen=True)
class _Camera:
    eye: np.ndarray
    forward: np.ndarray  # unit
    up: np.ndarray  # unit, orthogonal to forward (image up)


@dataclass
class _Entry:
    key: tuple
    uids: tuple[tuple[int, str], ...]  # (PyBullet body id, segmentation label)


def _import_pybullet():
    """Import pybullet without letting its C-level banner ("pybullet build time: ...") through.

    bklva's output is a table or a step log that users read or pipe into other tools, and
    its errors are one line each; the banner is printed by C code, so it must be silenced
    at the file-descriptor level.
    """
    if sys.modules.get("pybullet") is not None:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "wb") as null:
            for fd in saved:
                os.dup2(null.fileno(), fd)
            import pybullet

            # When the streams are files or pipes, C stdio may hold the banner in a buffer;
            # flush it into /dev/null now, or it would come out later, at exit.
            try:
                ctypes.CDLL(None).fflush(None)
            except (OSError, AttributeError):
                pass
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
    return pybullet


class Renderer:
    """Render scenes in a private PyBullet DIRECT client; ``close()`` (or ``with``) disconnects."""

    def __init__(self, width: int = 320, height: int = 240, fov_deg: float = 60.0):
        pybullet = _import_pybullet()

        self.width = int(width)
        self.height = int(height)
        self.fov_deg = float(fov_deg)  # vertical field of view, as PyBullet takes it
        self._p: Any = pybullet
        self._cid: int | None = pybullet.connect(pybullet.DIRECT)
        self._entries: dict[str, _Entry] = {}
        # Visual shapes are never freed by PyBullet, so reuse them across rebuilds.
        self._shapes: dict[tuple, int] = {}
        floor = [_Part("box", (FLOOR_HALF, FLOOR_HALF, 0.01), (0.0, 0.0, -0.01))]
        (self._floor,) = self._multibodies(floor, FLOOR_COLOR, ("floor",))
        self._projection = pybullet.computeProjectionMatrixFOV(
            self.fov_deg, self.width / self.height, NEAR, FAR, physicsClientId=self._cid
        )
        self.intrinsics = pinhole_intrinsics(self.width, self.height, self.fov_deg)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the PyBullet client; calling it again does nothing."""
        if self._cid is not None:
            self._p.disconnect(physicsClientId=self._cid)
            self._cid = None

    def __del__(self) -> None:
        # PyBullet caps the number of clients; do not leak one per forgotten renderer. At
        # interpreter shutdown pybullet may already be gone: nothing is left to free then.
        with contextlib.suppress(Exception):
            self.close()

    def render(self, state: SceneState, viewpoint: Viewpoint) -> tuple[RenderedView, ...]:
        """Return two frames, named "body" and "hand", in that order."""
        if self._cid is None:
            raise RuntimeError("the renderer is closed")
        shown = [b for b in state.bodies if b.visible]
        origins = {b.name: _resting_origin(b) for b in state.bodies}
        target = _target_point(state, viewpoint, origins)
        body_cam = _look_at(np.array([*state.robot_position, BODY_CAMERA_HEIGHT]), target)
        hand_cam = _hand_camera(state, viewpoint, target, body_cam)
        if state.held is not None and state.held in origins:
            origins[state.held] = _held_origin(state.body(state.held), hand_cam)

        self._sync(shown, origins)
        labels = _labels(shown)
        lut = self._label_lut(labels)
        return (self._frame("body", body_cam, labels, lut), self._frame("hand", hand_cam, labels, lut))

    # -- scene -------------------------------------------------------------------------

    def _sync(self, shown: list[Body], origins: dict[str, np.ndarray]) -> None:
        """Create, rebuild, move or remove PyBullet bodies so they match ``shown``."""
        p, cid = self._p, self._cid
        wanted = {b.name for b in shown}
        for name in sorted(set(self._entries) - wanted):
            for uid, _ in self._entries.pop(name).uids:
                p.removeBody(uid, physicsClientId=cid)
        for b in shown:
            key = (b.kind, tuple(b.size), tuple(b.color), b.filled, tuple(b.fill_color))
            entry = self._entries.get(b.name)
            if entry is not None and entry.key != key:
                for uid, _ in entry.uids:
                    p.removeBody(uid, physicsClientId=cid)
                entry = None
            if entry is None:
                uids = [(u, b.name) for u in self._multibodies(_parts(b), b.color, key + ("main",))]
                content = _content_parts(b)
                if content:
                    label = b.name + CONTENT_SUFFIX
                    uids += [(u, label) for u in self._multibodies(content, b.fill_color, key + ("content",))]
                entry = self._entries[b.name] = _Entry(key, tuple(uids))
            for uid, _ in entry.uids:
                p.resetBasePositionAndOrientation(uid, origins[b.name].tolist(), (0, 0, 0, 1), physicsClientId=cid)

    def _multibodies(self, parts: list[_Part], color: tuple[float, float, float], key: tuple) -> list[int]:
        """Create static bodies drawing ``parts`` at the origin; return their ids."""
        p, cid = self._p, self._cid
        out = []
        # PyBullet crashes on a visual shape array of more than 16 shapes.
        for start in range(0, len(parts), _MAX_SHAPES):
            chunk = parts[start : start + _MAX_SHAPES]
            shape = self._shapes.get(key + (start,))
            if shape is None:
                boxes = [q.shape == "box" for q in chunk]
                shape = p.createVisualShapeArray(
                    shapeTypes=[p.GEOM_BOX if is_box else p.GEOM_CYLINDER for is_box in boxes],
                    halfExtents=[list(q.dims) if is_box else [0, 0, 0] for q, is_box in zip(chunk, boxes)],
                    radii=[0.0 if is_box else q.dims[0] for q, is_box in zip(chunk, boxes)],
                    lengths=[0.0 if is_box else q.dims[1] for q, is_box in zip(chunk, boxes)],
                    rgbaColors=[[*(min(1.0, c * q.shade) for c in color), 1.0] for q in chunk],
                    visualFramePositions=[list(q.pos) for q in chunk],
                    visualFrameOrientations=[[0.0, 0.0, math.sin(q.yaw / 2), math.cos(q.yaw / 2)] for q in chunk],
                    physicsClientId=cid,
                )
                self._shapes[key + (start,)] = shape
            # No collision shape: nothing here is simulated, only drawn.
            out.append(p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, physicsClientId=cid))
        return out

    def _label_lut(self, labels: tuple[str, ...]) -> np.ndarray:
        """Map PyBullet body ids, shifted by one so that -1 (no object) is 0, to label indices."""
        index = {name: i for i, name in enumerate(labels)}
        pairs = [(uid, index[label]) for e in self._entries.values() for uid, label in e.uids]
        lut = np.zeros(max([self._floor, *(u for u, _ in pairs)]) + 2, dtype=np.int32)
        for uid, i in pairs:
            lut[uid + 1] = i
        return lut

    # -- cameras -----------------------------------------------------------------------

    def _frame(self, name: str, cam: _Camera, labels: tuple[str, ...], lut: np.ndarray) -> RenderedView:
        p = self._p
        view = p.computeViewMatrix(
            cam.eye.tolist(), (cam.eye + cam.forward).tolist(), cam.up.tolist(), physicsClientId=self._cid
        )
        _, _, rgba, zbuf, seg = p.getCameraImage(
            self.width,
            self.height,
            view,
            self._projection,
            lightDirection=list(LIGHT_DIRECTION),
            lightAmbientCoeff=0.55,
            lightDiffuseCoeff=0.5,
            lightSpecularCoeff=0.05,
            shadow=0,  # shadows more than double the time and add little
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=self._cid,
        )
        shape = (self.height, self.width)
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[:, :, :3])
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(shape)
        # PyBullet returns the OpenGL depth buffer; undo its perspective mapping.
        depth = (FAR * NEAR / (FAR - (FAR - NEAR) * zbuf)).astype(np.float32)
        seg = np.asarray(seg, dtype=np.int64).reshape(shape)
        segmentation = lut[np.clip(seg + 1, 0, len(lut) - 1)].astype(np.int32)
        # A label names only what this view shows: a full cup's content seen from the side is no label.
        return RenderedView(name, rgb, depth, segmentation, shown_labels(segmentation, labels), self.intrinsics.copy(),
                            _camera_pose(cam))


def pinhole_intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """Return the pinhole matrix of TinyRenderer's ``width`` x ``height`` image, vertical field of view ``fov_deg``.

    TinyRenderer samples pixel column ``u`` at x_ndc = 2u/W - 1 and, as it flips rows, row
    ``v`` at y_ndc = 1 - 2(v+1)/H; hence the principal point (W/2, H/2 - 1), not the
    image centre. Back-projecting a floor of known height pins this down to ~1e-5 m.
    """
    f = (height / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2 - 1], [0.0, 0.0, 1.0]])


def _camera_pose(cam: _Camera) -> np.ndarray:
    """Return the 4x4 camera-to-world transform, OpenCV axes (x right, y down, z forward)."""
    right = np.cross(cam.forward, cam.up)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, -cam.up, cam.forward, cam.eye
    return pose


def _look_at(eye: np.ndarray, target: np.ndarray) -> _Camera:
    forward = target - eye
    n = np.linalg.norm(forward)
    forward = forward / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    # Looking (nearly) straight down or up, world z cannot be "up" in the image: take +y.
    up_hint = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right)
    return _Camera(eye.astype(float), forward, np.cross(right, forward))


def _hand_camera(state: SceneState, viewpoint: Viewpoint, target: np.ndarray, body_cam: _Camera) -> _Camera:
    robot = np.array(state.robot_position, dtype=float)
    if viewpoint.mode == "hand_top":
        return _look_at(target + np.array([0.0, 0.0, HAND_DISTANCE]), target)
    if viewpoint.mode == "hand":
        away = robot - target[:2]
        n = np.linalg.norm(away)
        away = away / n if n > 1e-6 else np.array([0.0, -1.0])
        offset = np.array([*(away * math.cos(HAND_PITCH)), math.sin(HAND_PITCH)]) * HAND_DISTANCE
        return _look_at(target + offset, target)
    if viewpoint.mode == "body":
        eye = np.array([*robot, HAND_REST_HEIGHT])
        return _look_at(eye, eye + body_cam.forward)
    raise ValueError(f"unknown viewpoint mode {viewpoint.mode!r}")


def _target_point(state: SceneState, viewpoint: Viewpoint, origins: dict[str, np.ndarray]) -> np.ndarray:
    """Return the centre of the target's top face, the viewpoint's point, or the centre of the
    scene's bounding box without either."""
    if viewpoint.target is None and viewpoint.point is not None:
        return np.array([float(x) for x in viewpoint.point])
    if viewpoint.target is not None:
        b = state.body(viewpoint.target)
        return origins[b.name] + np.array([0.0, 0.0, b.size[2]])
    boxes = [(origins[b.name], np.array(b.size)) for b in state.bodies if b.visible and b.name != state.held]
    if not boxes:
        return np.array([*state.robot_position, 0.0]) + np.array([0.0, 1.0, 0.4])
    lo = np.min([o - [s[0] / 2, s[1] / 2, 0.0] for o, s in boxes], axis=0)
    hi = np.max([o + [s[0] / 2, s[1] / 2, s[2]] for o, s in boxes], axis=0)
    return (lo + hi) / 2


def _resting_origin(b: Body) -> np.ndarray:
    """Return where the body's bottom-face centre is drawn when nobody holds it."""
    o = np.array(b.position, dtype=float)
    if b.kind == "drawer" and b.open:
        o[1] -= b.size[1]
    return o


def _held_origin(b: Body, hand: _Camera) -> np.ndarray:
    half = np.array(b.size) / 2
    # Keep the near face in front of the camera even for a large body.
    ahead = max(HELD_AHEAD, float(np.abs(hand.forward) @ half) + 0.05)
    centre = hand.eye + ahead * hand.forward - HELD_BELOW * hand.up
    return centre - np.array([0.0, 0.0, half[2]])


def _labels(shown: list[Body]) -> tuple[str, ...]:
    names = {b.name for b in shown} | {b.name + CONTENT_SUFFIX for b in shown if _content_parts(b)}
    return ("", *sorted(names))


# -- geometry ------------------------------------------------------------------------------


def _box(cx: float, cy: float, cz: float, sx: float, sy: float, sz: float, shade: float = 1.0) -> _Part:
    """A box of full extents (sx, sy, sz) centred at (cx, cy, cz)."""
    return _Part("box", (sx / 2, sy / 2, sz / 2), (cx, cy, cz), 0.0, shade)


def _tray(sx: float, sy: float, sz: float) -> list[_Part]:
    """An open-top tray: a bottom and four walls that do not overlap (no coplanar faces to flicker)."""
    t = min(0.012, max(0.004, 0.05 * min(sx, sy)), sz / 2)
    h = sz - t
    return [
        _box(0, 0, t / 2, sx, sy, t),
        _box(0, -(sy - t) / 2, t + h / 2, sx, t, h),
        _box(0, (sy - t) / 2, t + h / 2, sx, t, h),
        _box(-(sx - t) / 2, 0, t + h / 2, t, sy - 2 * t, h),
        _box((sx - t) / 2, 0, t + h / 2, t, sy - 2 * t, h),
    ]


def _table(sx: float, sy: float, sz: float) -> list[_Part]:
    top = min(0.04, 0.25 * sz)
    leg = min(0.05, 0.15 * min(sx, sy))
    inset = min(0.03, 0.05 * min(sx, sy))
    lx, ly, lh = sx / 2 - inset - leg / 2, sy / 2 - inset - leg / 2, sz - top
    legs = [_box(ix * lx, iy * ly, lh / 2, leg, leg, lh, 0.8) for ix in (-1, 1) for iy in (-1, 1)]
    return [_box(0, 0, sz - top / 2, sx, sy, top), *legs]


def _drawer(sx: float, sy: float, sz: float) -> list[_Part]:
    # A front panel just outside the footprint shows on the cabinet face while the drawer is closed.
    panel = 0.012
    handle_w = min(0.12, sx / 3)
    return [
        *_tray(sx, sy, sz),
        _box(0, -sy / 2 - panel / 2, sz / 2, sx, panel, sz, 0.92),
        _box(0, -sy / 2 - panel - 0.01, sz * 0.6, handle_w, 0.02, min(0.02, sz / 4), 0.45),
    ]


def _sealed(sx: float, sy: float, sz: float) -> list[_Part]:
    # A lid slightly wider than the box tells a sealed box from a block of the same size.
    lid = min(0.02, sz / 4)
    over = 0.005
    body = _box(0, 0, (sz - lid) / 2, sx, sy, sz - lid)
    return [body, _box(0, 0, sz - lid / 2, sx + 2 * over, sy + 2 * over, lid, 0.85)]


def _scale(sx: float, sy: float, sz: float) -> list[_Part]:
    pad = min(0.005, sz / 3)
    m = min(0.01, 0.1 * min(sx, sy))
    return [_box(0, 0, (sz - pad) / 2, sx, sy, sz - pad), _box(0, 0, sz - pad / 2, sx - 2 * m, sy - 2 * m, pad, 0.7)]


@dataclass(frozen=True)
class _CupGeometry:
    r_out: float  # outer radius of the wall
    r_in: float  # inner radius of the wall
    r_open: float  # radius of the bore through the lid
    bottom: float  # thickness of the bottom disk
    lid: float  # thickness of the lid, i.e. the length of its bore
    content_top: float  # height of the content's top face above the cup's bottom


def _bore_length(r_open: float) -> float:
    """Return how long a bore of radius ``r_open`` must be to hide what lies below it from the "hand" view.

    The "hand" eye sits at horizontal distance ``e`` from the target's axis and height ``e``
    above its top (45 degrees). Its rays pass through both ends of a vertical bore of length
    ``L`` only while ``L < 2 * r_open * e / (e - r_open)``.
    """
    e = HAND_DISTANCE * math.cos(HAND_PITCH)
    return CUP_HIDE_MARGIN * 2 * r_open * e / (e - r_open)


def _cup_geometry(sx: float, sy: float, sz: float) -> _CupGeometry:
    """Choose the cup's proportions so that only a view from (nearly) straight above sees its content.

    A thick lid with a narrow bore covers the vessel and the content lies just under it:
    at ``CUP_FILL`` of the height where the lid above is long enough, lower where it is not.
    A cup too short for that gets a narrower bore.
    """
    r_out = min(sx, sy) / 2
    wall = min(0.008, max(0.003, 0.1 * r_out))
    r_in = r_out - wall
    r_open = min(CUP_OPENING * r_out, CUP_MAX_OPENING, r_in - 0.004)
    bottom = min(max(0.005, 0.06 * sz), sz / 4)
    content_top = max(min(CUP_FILL * sz, sz - _bore_length(r_open)), bottom + CONTENT_THICKNESS)
    lid = sz - content_top - CONTENT_GAP
    e = HAND_DISTANCE * math.cos(HAND_PITCH)
    r_open = min(r_open, lid * e / (2 * CUP_HIDE_MARGIN * e + lid))  # _bore_length inverted
    return _CupGeometry(r_out, r_in, r_open, bottom, lid, content_top)


def _cup(sx: float, sy: float, sz: float) -> list[_Part]:
    g = _cup_geometry(sx, sy, sz)
    n = CUP_SEGMENTS
    # Slabs as wide as the outer polygon's sides meet at the outside and overlap inside: no gaps.
    half_w = g.r_out * math.tan(math.pi / n)
    r_wall, r_lid = (g.r_out + g.r_in) / 2, (g.r_out + g.r_open) / 2
    wall_h = sz - g.bottom - g.lid
    parts = [_Part("cylinder", (g.r_out, g.bottom), (0.0, 0.0, g.bottom / 2))]
    for k in range(n):
        a = 2 * math.pi * k / n
        c, s = math.cos(a), math.sin(a)
        wall_at = (r_wall * c, r_wall * s, g.bottom + wall_h / 2)
        wall = _Part("box", ((g.r_out - g.r_in) / 2, half_w, wall_h / 2), wall_at, a)
        lid = _Part("box", ((g.r_out - g.r_open) / 2, half_w, g.lid / 2), (r_lid * c, r_lid * s, sz - g.lid / 2), a)
        parts += [wall, lid]
    return parts


_GEOMETRY = {
    "table": _table,
    "cabinet": lambda sx, sy, sz: [_box(0, 0, sz / 2, sx, sy, sz)],
    "drawer": _drawer,
    "box": _tray,
    "bin": _tray,
    "scale": _scale,
    "cup": _cup,
    "block": lambda sx, sy, sz: [_box(0, 0, sz / 2, sx, sy, sz)],
    "sealedbox": _sealed,
}


def _parts(b: Body) -> list[_Part]:
    """Return the primitives of ``b``, relative to its bottom-face centre."""
    try:
        build = _GEOMETRY[b.kind]
    except KeyError:
        raise ValueError(f"unknown body kind {b.kind!r} of {b.name!r}") from None
    return build(*(float(v) for v in b.size))


def _content_parts(b: Body) -> list[_Part]:
    """Return the content disk of a filled cup, or nothing."""
    if b.kind != "cup" or not b.filled:
        return []
    g = _cup_geometry(*(float(v) for v in b.size))
    return [_Part("cylinder", (g.r_in - 0.002, CONTENT_THICKNESS), (0.0, 0.0, g.content_top - CONTENT_THICKNESS / 2))]
