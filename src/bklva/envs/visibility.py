"""Which bodies the robot's cameras see, without rendering.

``bklva run --no-render`` and fast sweeps skip PyBullet, but what the robot can see
must still follow from where its cameras point: an object behind the robot, outside
the field of view, or hidden behind a cabinet is not in view, exactly as in the
rendered segmentation masks. This module casts one ray per sampled pixel of each
camera (the renderer's own poses and pinhole intrinsics, the renderer's own body
geometry) and keeps the nearest hit, so the frustum and occlusion are those of the
rendered frames; a body counts as visible in a camera when its hits, scaled back to
full-resolution pixels, reach the same ``min_pixels`` the masks are judged by.

Simplifications, all conservative about what occludes: a cup is its bounding box (its
lid and walls; the content disk inside it is never a body of its own), a cylinder is
its bounding box. Sampling every second pixel row and column keeps a view at about a
quarter of the rays; objects near the ``min_pixels`` threshold can come out either
way, as they can between two renderings of slightly different size.
"""

from __future__ import annotations

import math

import numpy as np

from bklva.envs import render as R
from bklva.tasks.scene import Body, SceneState, Viewpoint
from bklva.tasks.world import World, scene_state

STEP = 2  # sample every STEP-th pixel in each direction


def _boxes(b: Body, origin: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Axis-aligned boxes (lo, hi) in world coordinates that make up ``b`` drawn at ``origin``."""
    sx, sy, sz = (float(v) for v in b.size)
    if b.kind == "cup":
        r = min(sx, sy) / 2
        return [(origin + [-r, -r, 0.0], origin + [r, r, sz])]
    out = []
    for part in R._parts(b):
        c = origin + np.array(part.pos)
        if part.shape == "box":
            hx, hy, hz = part.dims
            if part.yaw:
                ca, sa = abs(math.cos(part.yaw)), abs(math.sin(part.yaw))
                hx, hy = ca * hx + sa * hy, sa * hx + ca * hy
        else:  # cylinder: radius, length, axis along z
            hx = hy = part.dims[0]
            hz = part.dims[1] / 2
        h = np.array([hx, hy, hz])
        out.append((c - h, c + h))
    return out


def _camera_rays(cam: R._Camera, width: int, height: int, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions in world coordinates for every STEP-th pixel, and each ray's cosine
    to the optical axis (depth along the axis = distance along the ray x cosine)."""
    us = np.arange(0, width, STEP, dtype=float)
    vs = np.arange(0, height, STEP, dtype=float)
    u, v = np.meshgrid(us, vs)
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    norm = np.linalg.norm(d_cam, axis=1)
    pose = R._camera_pose(cam)
    return (d_cam @ pose[:3, :3].T) / norm[:, None], 1.0 / norm


def _hits(eye: np.ndarray, dirs: np.ndarray, cosine: np.ndarray, boxes: np.ndarray, owner: np.ndarray,
          n_bodies: int, rects: list[tuple[int, int, int, int]], grid: tuple[int, int]) -> np.ndarray:
    """Per body, how many rays hit it first: a depth buffer over the sampled pixels, filled box
    by box with an exact ray-box (slab) test on the pixels of the box's screen rectangle,
    clipped to the renderer's near and far planes."""
    rows, cols = grid
    depth = np.full(rows * cols, np.inf)
    who = np.zeros(rows * cols, dtype=int)
    ids = np.arange(rows * cols).reshape(rows, cols)
    for (lo, hi), o, (r0, r1, c0, c1) in zip(boxes, owner, rects):
        sel = ids[r0:r1, c0:c1].ravel()
        if sel.size == 0:
            continue
        d = dirs[sel]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d  # inf where a component is 0
            t1, t2 = (lo - eye) * inv, (hi - eye) * inv
        # A ray parallel to a slab: inside it for every t (nan from 0 * inf) or never.
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        tnear = np.maximum(np.minimum(t1, t2).max(axis=1), R.NEAR / cosine[sel])
        tfar = np.maximum(t1, t2).min(axis=1)
        closer = (tfar >= tnear) & (tnear <= R.FAR / cosine[sel]) & (tnear < depth[sel])
        depth[sel[closer]] = tnear[closer]
        who[sel[closer]] = o
    return np.bincount(who[np.isfinite(depth)], minlength=n_bodies)


def _screen_rects(cam: R._Camera, boxes: np.ndarray, intrinsics: np.ndarray, width: int, height: int,
                  grid: tuple[int, int]) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """Which boxes may show in the view, and for each the sampled rows and columns it can cover.

    A box all of whose corners lie beyond one of the frustum's planes cannot show; a box
    reaching behind the near plane may cover any pixel; otherwise its corners' projections
    bound it (a box is convex)."""
    pose = R._camera_pose(cam)
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    corners = np.stack([boxes[:, idx[:, 0], 0], boxes[:, idx[:, 1], 1], boxes[:, idx[:, 2], 2]], axis=-1)  # (M, 8, 3)
    local = (corners - pose[:3, 3]) @ pose[:3, :3]  # camera coordinates (x right, y down, z forward)
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    outside = [z < R.NEAR, fx * x + cx * z < 0, fx * x + (cx - width) * z > 0,
               fy * y + cy * z < 0, fy * y + (cy - height) * z > 0]
    keep = ~np.any([o.all(axis=1) for o in outside], axis=0)
    rows, cols = grid
    rects = []
    for m in np.flatnonzero(keep):
        if (z[m] <= R.NEAR).any():
            rects.append((0, rows, 0, cols))
            continue
        u = fx * x[m] / z[m] + cx
        v = fy * y[m] / z[m] + cy
        c0 = max(0, int(math.floor(u.min() / STEP)))
        c1 = min(cols, int(math.ceil(u.max() / STEP)) + 1)
        r0 = max(0, int(math.floor(v.min() / STEP)))
        r1 = min(rows, int(math.ceil(v.max() / STEP)) + 1)
        rects.append((r0, r1, c0, c1))
    return keep, rects


def visible_bodies(state: SceneState, viewpoint: Viewpoint, *, width: int = 320, height: int = 240,
                   fov_deg: float = 60.0, min_pixels: int = 12) -> dict[str, frozenset[str]]:
    """For each camera ("body", "hand"), the names of the bodies covering at least ``min_pixels`` pixels.

    The cameras are placed as ``Renderer.render`` places them; bodies with ``visible=False``
    (inside a closed drawer) are absent, as they are from the rendered scene.
    """
    shown = [b for b in state.bodies if b.visible]
    origins = {b.name: R._resting_origin(b) for b in state.bodies}
    target = R._target_point(state, viewpoint, origins)
    body_cam = R._look_at(np.array([*state.robot_position, R.BODY_CAMERA_HEIGHT]), target)
    hand_cam = R._hand_camera(state, viewpoint, target, body_cam)
    if state.held is not None and state.held in origins:
        origins[state.held] = R._held_origin(state.body(state.held), hand_cam)
    floor = (np.array([-R.FLOOR_HALF, -R.FLOOR_HALF, -0.02]), np.array([R.FLOOR_HALF, R.FLOOR_HALF, 0.0]))
    boxes, owner = [floor], [0]
    names = ["", *(b.name for b in shown)]
    for i, b in enumerate(shown, 1):
        for lo, hi in _boxes(b, origins[b.name]):
            boxes.append((lo, hi))
            owner.append(i)
    box_arr = np.array([[lo, hi] for lo, hi in boxes], dtype=float)
    owner_arr = np.array(owner, dtype=int)
    intrinsics = R.pinhole_intrinsics(width, height, fov_deg)
    out = {}
    for name, cam in (("body", body_cam), ("hand", hand_cam)):
        dirs, cosine = _camera_rays(cam, width, height, intrinsics)
        grid = (len(range(0, height, STEP)), len(range(0, width, STEP)))
        keep, rects = _screen_rects(cam, box_arr, intrinsics, width, height, grid)
        counts = _hits(cam.eye, dirs, cosine, box_arr[keep], owner_arr[keep], len(names), rects, grid) * STEP * STEP
        out[name] = frozenset(names[i] for i in range(1, len(names)) if counts[i] >= min_pixels)
    return out


# Camera resolutions to choose from for a large scene, smallest first (4:3, as the default 320 x 240).
RESOLUTIONS = ((320, 240), (640, 480), (960, 720), (1280, 960))


def framing_resolution(state: SceneState, viewpoint: Viewpoint, *, min_pixels: int = 12,
                       resolutions=RESOLUTIONS) -> tuple[int, int] | None:
    """The smallest camera resolution at which the views from ``viewpoint`` show every body not
    shut away (``visible``), counting a body seen by either camera; None where none does.

    Generated scenes grow along a line: the robot stands back to frame them all (``scene_state``),
    so at 64 drawers or 64 cups a cup or a drawer front is a few pixels at 320 x 240, below the
    ``min_pixels`` an object needs to be detected, and the agent would see none of them.
    """
    wanted = {b.name for b in state.bodies if b.visible and b.name != state.held}
    for width, height in resolutions:
        views = visible_bodies(state, viewpoint, width=width, height=height, min_pixels=min_pixels)
        if wanted <= set().union(*views.values()):
            return width, height
    return None


def _shows_all(state: SceneState, viewpoint: Viewpoint, width: int, height: int, min_pixels: int) -> bool:
    wanted = {b.name for b in state.bodies if b.visible and b.name != state.held}
    views = visible_bodies(state, viewpoint, width=width, height=height, min_pixels=min_pixels)
    return wanted <= set().union(*views.values())


def start_framing(world: World, *, width: int = 320, height: int = 240, min_pixels: int = 12,
                  resolutions=RESOLUTIONS) -> tuple[Viewpoint, tuple[int, int]]:
    """The view the robot starts from and its cameras' resolution, so that the start views show
    every body the task starts with (all but those shut in a closed drawer).

    The task's own start view is kept where it shows them all at ``width`` x ``height``; else
    the robot stands back to frame the whole scene (the body camera, no target: ``scene_state``
    places it); else the same two views are tried at the larger ``resolutions``, smallest
    first. A task's own view can leave a body out as the task grows: cup-pick-place looks at
    its table, and from 6 cups on the table is so wide that the box beside it falls outside
    the body camera, so the agent starts without knowing where the cups go. Where no
    resolution frames them all, the task's view at ``width`` x ``height`` is returned.
    """
    state = frozenset(world.atoms)
    views = [world.start_view]
    if world.start_view != Viewpoint("body", None):
        views.append(Viewpoint("body", None))
    sizes = [(width, height)] + [(w, h) for w, h in resolutions if w * h > width * height]
    for w, h in sizes:
        for view in views:
            if _shows_all(scene_state(world, state, view), view, w, h, min_pixels):
                return view, (w, h)
    return world.start_view, (width, height)
