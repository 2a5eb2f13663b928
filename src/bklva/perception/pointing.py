"""Object pointing in Molmo's format, masks, and localisation in the world frame: a detector.

Molmo answers "point to ..." with ``<point x="61.5" y="40.2" alt="cup">cup</point>`` or
``<points x1=".." y1=".." x2=".." y2=".." alt="cups">cups</points>``, coordinates in
percent of the image width and height. ``parse_points`` reads both. A pointer asks an
OpenAI-compatible endpoint that serves Molmo (vLLM does) or, with the ``molmo`` extra,
runs it in-process through Hugging Face ``transformers``. A mask comes from SAM (the
``sam`` extra) or, without it, from a stated fallback: the pixels around the point whose
depth lies within 3 cm of the point's (a window about 12 cm across at the point's depth).
Depth back-projection through the camera's intrinsics and pose puts the object in the
global frame, for the agent's data association; points on the same object (two cameras,
two points) are merged. ``PointingDetector`` is the detector interface's model
implementation: it proposes no names (the agent names what it finds), and it reads only
each view's image, depth, intrinsics and pose - never the simulator's segmentation.

Nothing a model says raises: an unreadable or out-of-image point, a point on empty
depth, a point on something larger than the type it was asked for can be, and an
endpoint that fails or times out give no detection and a reason in ``last`` (the step
record shows it). Only when every request of one call fails is that a ``ModelError``:
the agent then ends the episode stuck, with the model error as its reason.
"""

from __future__ import annotations

import base64
import io
import re
import time
from dataclasses import dataclass

import numpy as np
import scipy  # scipy.ndimage loads on first use (it takes about a second), not at import
from PIL import Image

from bklva.errors import BklvaError, ModelError
from bklva.models.types import Accounting, ChatModel, ChatResult
from bklva.observation import CameraFrame, Observation
from bklva.perception.base import Detection, Sighting
from bklva.perception.geometry import mask_position, pixel_points
from bklva.perception.images import image_data_url
from bklva.perception.masks import encode_mask

_ATTR = re.compile(r'(\w+)\s*=\s*"([^"]*)"')
_TAG = re.compile(r"<(points?)\b([^>]*)>(.*?)</\1>", re.S | re.I)


@dataclass(frozen=True)
class Point:
    label: str
    u: float  # pixel column
    v: float  # pixel row


def parse_points(text: str, width: int, height: int, problems: list[str] | None = None) -> list[Point]:
    """Every point in a Molmo reply, in pixels; malformed tags are skipped, never raised on.

    ``problems`` (if given) collects why a tag or a coordinate pair was skipped.
    """
    out = []
    problems = [] if problems is None else problems
    if not isinstance(text, str):
        problems.append("the reply is not text")
        return out
    for tag, attrs, inner in _TAG.findall(text or ""):
        a = {k.lower(): v for k, v in _ATTR.findall(attrs)}
        label = (inner.strip() or a.get("alt", "")).strip()
        pairs = []
        if tag.lower() == "point":
            pairs.append((a.get("x"), a.get("y")))
        else:
            k = 1
            while f"x{k}" in a and f"y{k}" in a:
                pairs.append((a[f"x{k}"], a[f"y{k}"]))
                k += 1
        if not pairs:
            problems.append(f"a <{tag}> tag without coordinates")
        for x, y in pairs:
            try:
                px, py = float(x), float(y)
            except (TypeError, ValueError):
                problems.append(f"unreadable coordinates x={x!r} y={y!r}")
                continue
            if not (np.isfinite(px) and np.isfinite(py)):
                problems.append(f"coordinates not finite: x={x!r} y={y!r}")
            elif 0.0 <= px <= 100.0 and 0.0 <= py <= 100.0:
                out.append(Point(label, px / 100.0 * (width - 1), py / 100.0 * (height - 1)))
            else:
                problems.append(f"a point outside the image: x={px:g}% y={py:g}%")
    return out


# What the pointer asks for, per type of the robot domain (a phrase a pointing model knows).
POINTING_LABELS = {
    "cup": "cup", "block": "block", "sealedbox": "sealed box", "drawer": "drawer",
    "receptacle": "box or bin", "surface": "table or cabinet", "scale": "scale",
}
# The largest a body of a small type can be across (metres): a point whose mask is wider lies on
# something else (the table behind a cup, the floor); larger types have no such bound.
MAX_SPAN = {"cup": 0.16, "block": 0.14, "sealedbox": 0.2}
WINDOW_METRES = 0.12  # half-width of the depth-window mask at the point's depth
# Points of one type this close (metres) in two cameras are one object: about half the smallest
# extent of a body of that type, so that two views of one table merge but two stacked drawers do
# not. In one image only points whose masks overlap merge.
MERGE_RADIUS = {"cup": 0.09, "block": 0.07, "sealedbox": 0.09, "drawer": 0.5, "scale": 0.2,
                "receptacle": 0.3, "surface": 0.6}
# Drawers are wide and stacked: height counts this many times over in their distances.
VERTICAL_WEIGHT = {"drawer": 3.0}


def type_distance(a, b, typ: str) -> float:
    """Distance between two points as it matters for objects of ``typ`` (height weighted for drawers)."""
    w = VERTICAL_WEIGHT.get(typ, 1.0)
    return float(np.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (w * (a[2] - b[2])) ** 2))
MIN_PIXELS = 30  # a small object's mask with fewer pixels is a sliver (mostly hidden): not placed
MIN_ACROSS_PX = 4  # nor one narrower than this across (an edge or a rim, whatever its length)
FOREGROUND_MARGIN = 0.02  # metres nearer the camera a blob must be to count as in front of another
GIVE_UP_AFTER = 2  # the first requests of a detection that all fail end it (the endpoint is down)
SNAP_PX = 12  # how far from a model's point a small object is looked for, when the point misses it
FLOOR_HEIGHT = 0.015  # metres above the floor plane below which a whole mask is the floor
EMPTY_DEPTH = (0.02, 19.0)  # depth outside this (metres) is no surface: nothing was hit there


def pointing_prompt(label: str) -> str:
    return f"Point to every {label} in the image."


def depth_window_mask(frame: CameraFrame, u: float, v: float, radius: int | None = 12,
                      tolerance: float = 0.03) -> np.ndarray:
    """Fallback mask without SAM: pixels near the point at about the point's depth.

    ``radius`` in pixels; ``None`` makes the window ``WINDOW_METRES`` wide on each side at the
    point's depth (so that a point on a flat surface grows a mask wider than a small object).
    """
    h, w = frame.depth.shape
    r0, c0 = int(round(v)), int(round(u))
    mask = np.zeros((h, w), dtype=bool)
    if not (0 <= r0 < h and 0 <= c0 < w):
        return mask
    d0 = float(frame.depth[r0, c0])
    if radius is None:
        f = float(frame.intrinsics[0, 0]) or 1.0
        radius = int(np.clip(WINDOW_METRES * f / max(d0, 1e-3), 4, 80))
    rs, cs = slice(max(0, r0 - radius), min(h, r0 + radius + 1)), slice(max(0, c0 - radius), min(w, c0 + radius + 1))
    band = np.abs(frame.depth[rs, cs] - d0) <= tolerance
    # Only the pixels joined to the point: elsewhere in the window the floor or the back of a
    # drawer passes through the same depth (seen from above, a contour of the floor can be as
    # near as a block's top), and those pixels are no part of what was pointed at.
    labels, _ = scipy.ndimage.label(band)
    seed = labels[r0 - rs.start, c0 - cs.start]
    if seed:
        mask[rs, cs] = labels == seed
    return mask


def _touches_window(frame: CameraFrame, mask: np.ndarray, u: float, v: float) -> bool:
    """Whether a depth-window mask reaches the window's edge inside the image (so it continues beyond)."""
    h, w = frame.depth.shape
    r0, c0 = int(round(v)), int(round(u))
    if not (0 <= r0 < h and 0 <= c0 < w):
        return False
    f = float(frame.intrinsics[0, 0]) or 1.0
    radius = int(np.clip(WINDOW_METRES * f / max(float(frame.depth[r0, c0]), 1e-3), 4, 80))
    top, bottom, left, right = r0 - radius, r0 + radius, c0 - radius, c0 + radius
    cs, rs = slice(max(0, left), min(w, right + 1)), slice(max(0, top), min(h, bottom + 1))
    return bool((top >= 0 and mask[top, cs].any()) or (bottom < h and mask[bottom, cs].any())
                or (left >= 0 and mask[rs, left].any()) or (right < w and mask[rs, right].any()))


def _off_the_floor(frame: CameraFrame, mask: np.ndarray) -> np.ndarray:
    """``mask`` without the pixels whose world point lies on the floor plane (z below FLOOR_HEIGHT)."""
    rows, cols = np.nonzero(mask)
    z = frame.depth[rows, cols]
    on_floor = (z > EMPTY_DEPTH[0]) & (z < EMPTY_DEPTH[1]) & (pixel_points(frame, rows, cols)[2] < FLOOR_HEIGHT)
    if not on_floor.any():
        return mask
    out = mask.copy()
    out[rows[on_floor], cols[on_floor]] = False
    return out


def _depth_of(frame: CameraFrame, mask: np.ndarray) -> float:
    """The median camera depth of a mask's pixels."""
    return float(np.median(frame.depth[mask])) if mask.any() else float("inf")


def _thinnest_px(mask: np.ndarray) -> int:
    """The smaller side of a mask's bounding box, in pixels (0 for an empty mask)."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return 0
    return int(min(rows.max() - rows.min(), cols.max() - cols.min())) + 1


def _cut_by_edge(mask: np.ndarray) -> bool:
    """Whether a mask reaches the border of the image (the object continues beyond it)."""
    return bool(mask[0, :].any() or mask[-1, :].any() or mask[:, 0].any() or mask[:, -1].any())


def mask_points(frame: CameraFrame, mask: np.ndarray) -> np.ndarray:
    """The world points (3 x N) of a mask's pixels that hit a surface."""
    rows, cols = np.nonzero(mask)
    z = frame.depth[rows, cols]
    ok = (z > EMPTY_DEPTH[0]) & (z < EMPTY_DEPTH[1])
    return pixel_points(frame, rows[ok], cols[ok])


class SamMasker:
    """Masks from SAM through ``transformers`` (optional extra ``sam``; weights must be on disk)."""

    def __init__(self, model_path: str):
        try:
            import torch  # noqa: F401
            from transformers import SamModel, SamProcessor
        except ImportError:
            raise BklvaError("SAM needs the 'sam' extra: pip install 'bklva[sam]'") from None
        self.processor = SamProcessor.from_pretrained(model_path, local_files_only=True)
        self.model = SamModel.from_pretrained(model_path, local_files_only=True)

    def __call__(self, frame: CameraFrame, u: float, v: float) -> np.ndarray:
        import torch

        inputs = self.processor(frame.rgb, input_points=[[[u, v]]], return_tensors="pt")
        with torch.no_grad():
            out = self.model(**inputs)
        masks = self.processor.image_processor.post_process_masks(
            out.pred_masks, inputs["original_sizes"], inputs["reshaped_input_sizes"])
        best = int(out.iou_scores[0, 0].argmax())
        return masks[0][0, best].numpy().astype(bool)


class PointingDetector:
    """Detections by pointing: one question per object kind and camera, to a Molmo-format endpoint.

    ``model``: any ``ChatModel`` (``OpenAIChat`` against an OpenAI-compatible server that
    serves Molmo, or ``TransformersMolmo`` in-process). ``kinds``: object type -> what to
    point at (default ``POINTING_LABELS``). ``masker``: ``SamMasker`` or the depth window.
    """

    own_names = True

    def __init__(self, model: ChatModel, kinds: dict[str, str] | None = None, *, masker=None,
                 camera: str | None = None, max_tokens: int = 256):
        self.model = model
        self.kinds = dict(kinds or POINTING_LABELS)
        self.masker = masker
        self.camera = camera  # only this camera; None: every camera
        self.max_tokens = max_tokens
        self.last: dict = {}
        self.failed_calls = 0

    @property
    def accounting(self):
        return getattr(self.model, "accounting", None)

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        found: list[Detection] = []
        record: dict = {"points": [], "rejected": [], "errors": [], "calls": 0}
        failures = 0
        for frame in observation.cameras:
            if self.camera is not None and frame.name != self.camera:
                continue
            url = image_data_url(frame.rgb)
            h, w = frame.depth.shape
            for typ, label in sorted(self.kinds.items()):
                messages = [{"role": "user", "content": [
                    {"type": "text", "text": pointing_prompt(label)},
                    {"type": "image_url", "image_url": {"url": url}}]}]
                record["calls"] += 1
                try:
                    reply = self.model.chat(messages, temperature=0.0, max_tokens=self.max_tokens).text
                except ModelError as exc:
                    failures += 1
                    record["errors"].append({"camera": frame.name, "type": typ, "error": exc.message})
                    if failures == record["calls"] >= GIVE_UP_AFTER:
                        # Every request so far failed (each after the client's own retries): the
                        # endpoint is down, and the other requests would each wait out the timeout.
                        self.last = record
                        self.failed_calls += 1
                        raise ModelError(f"the pointing model answered none of the first {failures} requests "
                                         f"(the rest were not sent): {exc.message}") from exc
                    continue
                problems: list[str] = []
                points = parse_points(reply, w, h, problems)
                for why in problems:
                    record["rejected"].append({"camera": frame.name, "type": typ, "reason": why})
                for p in points:
                    d = self._locate(frame, typ, label, p, record)
                    if d is not None:
                        found.append(d)
        self.last = record
        if record["calls"] and failures == record["calls"]:
            self.failed_calls += 1
            raise ModelError(f"the pointing model answered none of {failures} requests: {record['errors'][-1]['error']}")
        return merge_detections(found)

    def _locate(self, frame: CameraFrame, typ: str, label: str, p: Point, record: dict) -> Detection | None:
        where = {"camera": frame.name, "type": typ, "u": round(p.u, 1), "v": round(p.v, 1)}
        d0 = float(frame.depth[int(round(p.v)), int(round(p.u))])
        limit = MAX_SPAN.get(typ)
        if not (EMPTY_DEPTH[0] < d0 < EMPTY_DEPTH[1]) or not np.isfinite(d0):
            snapped = self._snap(frame, typ, p, limit if limit is not None else np.inf)
            if snapped is None:
                record["rejected"].append({**where, "reason": f"a point on empty depth ({d0:.2f} m)"})
                return None
            p = snapped[0]
            where = {**where, "snapped_to": [round(p.u, 1), round(p.v, 1)]}
        mask, pts, span = self._mask(frame, typ, p.u, p.v)
        if pts.shape[1] == 0:
            record["rejected"].append({**where, "reason": "an empty mask"})
            return None
        if limit is not None and span > limit:
            # A pointing model's point may fall just off a small object: look for one close by
            # (the nearest pixel within SNAP_PX whose mask is as small as the type can be).
            snapped = self._snap(frame, typ, p, limit)
            if snapped is None:
                what = "runs past the depth window" if span == float("inf") else f"spans {span:.2f} m"
                record["rejected"].append({**where, "reason": f"the mask {what}, more than a {label} can, "
                                                              f"and nothing that small is within {SNAP_PX} px"})
                return None
            p, mask, pts, span = snapped
            where = {**where, "snapped_to": [round(p.u, 1), round(p.v, 1)]}
        elif limit is not None:
            # A point just off a small object may land on what it stands on, where a band of equal
            # depth between two objects looks as small as one. Objects stand in front of their
            # support: a blob close by that is nearer the camera is what was meant.
            snapped = self._snap(frame, typ, p, limit)
            if snapped is not None and _depth_of(frame, snapped[1]) < _depth_of(frame, mask) - FOREGROUND_MARGIN:
                p, mask, pts, span = snapped
                where = {**where, "snapped_to": [round(p.u, 1), round(p.v, 1)]}
        if limit is not None and int(mask.sum()) < MIN_PIXELS:
            # A sliver behind something else: too little of it shows to place it (its median is
            # wherever the occluder's edge runs). Another view shows more of it.
            record["rejected"].append({**where, "reason": f"too little of it shows ({int(mask.sum())} px)"})
            return None
        if limit is not None and _thinnest_px(mask) < MIN_ACROSS_PX:
            # A strip a few pixels across is an edge (a box's wall, a table's rim) or the last of
            # something hidden, not a small object seen: a false point there would otherwise
            # place an object, or move one the robot just put down, onto the edge.
            record["rejected"].append({**where, "reason": f"a sliver ({_thinnest_px(mask)} px across)"})
            return None
        if limit is not None and _cut_by_edge(mask):
            # Part of a small object lies outside the image: the median of what is left sits off
            # its centre by up to half its size, enough to give a neighbour's place or none at
            # all. Another view shows it whole.
            record["rejected"].append({**where, "reason": "the mask is cut by the image edge"})
            return None
        if float(np.percentile(pts[2], 90)) < FLOOR_HEIGHT:
            # The robot knows its floor plane (z = 0): a mask lying flat on it is the floor, no object.
            record["rejected"].append({**where, "reason": "a point on the floor"})
            return None
        # Floor pixels are part of no object (a cabinet's base meets the floor at one depth):
        # the position comes from the rest.
        mask = _off_the_floor(frame, mask)
        pos = mask_position(frame, mask)
        if pos is None or not np.all(np.isfinite(pos)):
            record["rejected"].append({**where, "reason": "no position from the mask"})
            return None
        if limit is not None and np.isfinite(span):
            # Depth shows a small object's near side: its centre lies about half its size further
            # along the ray. Without this step two cameras place one box up to its size apart.
            ray = pos - frame.pose[:3, 3]
            norm = float(np.linalg.norm(ray))
            if norm > 1e-6:
                pos = pos + ray / norm * min(span, limit) / 2
        box, rle = encode_mask(mask)
        record["points"].append({**where, "label": label, "box": list(box)})
        sight = Sighting(frame.name, round(p.u, 1), round(p.v, 1), label, box, rle)
        return Detection("", typ, label, tuple(round(float(x), 3) for x in pos), round(span / 2, 3), (sight,),
                         partial=_cut_by_edge(mask))


    def _mask(self, frame: CameraFrame, typ: str, u: float, v: float):
        """The mask at a point, its world points, and its span (infinite for a small type whose
        depth-window mask runs into the window's edge: it is part of something larger)."""
        if self.masker is not None:
            mask = self.masker(frame, u, v)
            bounded = True
        else:
            # Small things are told from what they stand on by a tighter depth tolerance.
            mask = depth_window_mask(frame, u, v, radius=None, tolerance=0.012 if typ in MAX_SPAN else 0.03)
            bounded = typ not in MAX_SPAN or not _touches_window(frame, mask, u, v)
        pts = mask_points(frame, mask)
        if pts.shape[1] == 0:
            return mask, pts, 0.0
        lo, hi = np.percentile(pts, 10, axis=1), np.percentile(pts, 90, axis=1)
        return mask, pts, float(np.max(hi - lo)) if bounded else float("inf")

    def _snap(self, frame: CameraFrame, typ: str, p: Point, limit: float):
        h, w = frame.depth.shape
        offsets = sorted(((du, dv) for du in range(-SNAP_PX, SNAP_PX + 1, 3) for dv in range(-SNAP_PX, SNAP_PX + 1, 3)
                          if 0 < du * du + dv * dv <= SNAP_PX * SNAP_PX), key=lambda o: o[0] ** 2 + o[1] ** 2)
        best = None  # the nearest to the camera of the blobs that fit, the closest to the point among equals
        for du, dv in offsets:
            u, v = p.u + du, p.v + dv
            if not (0 <= int(round(u)) < w and 0 <= int(round(v)) < h):
                continue  # a pixel index, rounded, must lie in the image (319.6 is column 320)
            d0 = float(frame.depth[int(round(v)), int(round(u))])
            if not (EMPTY_DEPTH[0] < d0 < EMPTY_DEPTH[1]):
                continue
            mask, pts, span = self._mask(frame, typ, u, v)
            if pts.shape[1] >= 4 and span <= limit and float(np.percentile(pts[2], 90)) >= FLOOR_HEIGHT:
                depth = _depth_of(frame, mask)
                if best is None or depth < best[0] - FOREGROUND_MARGIN:
                    best = (depth, (Point(p.label, u, v), mask, pts, span))
        return None if best is None else best[1]


MolmoPointer = PointingDetector  # the name this class had before it became a detector


def _same_object(a: Detection, b: Detection, radius: float) -> bool:
    """Two points of one type are one object when seen from different cameras close together, or, in
    one image, when their masks overlap (a pointer gives each object in an image its own point)."""
    if type_distance(a.position, b.position, a.type) > radius:
        return False
    cams_a = {s.camera for s in a.sightings}
    shared = cams_a & {s.camera for s in b.sightings}
    if not shared:
        return True
    for sa in a.sightings:
        for sb in b.sightings:
            if sa.camera == sb.camera and _boxes_overlap(sa.box, sb.box):
                return True
    return False


def _boxes_overlap(p, q) -> bool:
    return p[0] < q[0] + q[2] and q[0] < p[0] + p[2] and p[1] < q[1] + q[3] and q[1] < p[1] + p[3]


def merge_detections(found: list[Detection]) -> tuple[Detection, ...]:
    """Points on the same object (two cameras, two points) as one detection: same type, within the merge radius."""
    groups: list[list[Detection]] = []
    for d in found:
        r = MERGE_RADIUS.get(d.type, 0.06)
        for g in groups:
            if g[0].type == d.type and any(_same_object(x, d, r) for x in g):
                g.append(d)
                break
        else:
            groups.append([d])
    out = []
    for g in groups:
        whole = [d for d in g if not d.partial] or g  # views cut by the image edge place it only where none other does
        pos = tuple(round(float(x), 3) for x in np.median(np.array([d.position for d in whole]), axis=0))
        ext = max(d.extent or 0.0 for d in g)
        out.append(Detection("", g[0].type, g[0].description, pos, ext, tuple(s for d in g for s in d.sightings),
                             partial=all(d.partial for d in g)))
    return tuple(out)


class TransformersMolmo:
    """Molmo in-process through ``transformers`` (optional extra ``molmo``), as a ChatModel.

    Weights are read from ``model_path`` on disk only (``local_files_only``): nothing is
    downloaded at run time. Only what ``MolmoPointer`` sends is supported: one user turn
    with a text part and one image.
    """

    def __init__(self, model_path: str, *, max_new_tokens: int = 200):
        try:
            import torch  # noqa: F401
            from transformers import AutoModelForCausalLM, AutoProcessor
        except ImportError:
            raise BklvaError("in-process Molmo needs the 'molmo' extra: pip install 'bklva[molmo]'") from None
        self.processor = AutoProcessor.from_pretrained(model_path, trust_remote_code=True, local_files_only=True)
        self.model = AutoModelForCausalLM.from_pretrained(model_path, trust_remote_code=True, local_files_only=True)
        self.max_new_tokens = max_new_tokens
        self.accounting = Accounting()

    def chat(self, messages, *, temperature=None, max_tokens=None, json_schema=None, sample=0):
        from transformers import GenerationConfig

        parts = messages[-1]["content"]
        text = next(p["text"] for p in parts if p["type"] == "text")
        url = next(p["image_url"]["url"] for p in parts if p["type"] == "image_url")
        image = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB")
        start = time.perf_counter()
        inputs = self.processor.process(images=[image], text=text)
        inputs = {k: v.unsqueeze(0) for k, v in inputs.items()}
        out = self.model.generate_from_batch(
            inputs, GenerationConfig(max_new_tokens=max_tokens or self.max_new_tokens, stop_strings="<|endoftext|>"),
            tokenizer=self.processor.tokenizer)
        n_in = inputs["input_ids"].size(1)
        reply = self.processor.tokenizer.decode(out[0, n_in:], skip_special_tokens=True)
        r = ChatResult(reply, False, n_in, int(out.size(1) - n_in), time.perf_counter() - start)
        self.accounting.add(r)
        return r
