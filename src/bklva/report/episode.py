"""The episode page's data: one view per step, computed from the record."""

from __future__ import annotations

import base64
import io
import os
import re
import struct
from pathlib import Path
from urllib.parse import quote

import numpy as np
from PIL import Image, ImageDraw

from bklva.errors import BklvaError
from bklva.outputs import read_bytes, write_inside
from bklva.perception.masks import decode_mask

_CAMERA = re.compile(r"step\d+_(.+)\.[A-Za-z0-9]+$")
_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".gif": "image/gif", ".webp": "image/webp"}
THUMB = 160  # thumbnail width in CSS pixels
MAX_IMAGE_BYTES = 64 * 2**20  # a camera frame is far smaller; a bigger "image" is not shown


def href(target: Path, page_dir: Path) -> str:
    """A relative, percent-quoted URL from the page's folder to ``target`` (works from file://)."""
    rel = os.path.relpath(os.path.abspath(target), os.path.abspath(page_dir))
    # Quoting ':' too keeps a hostile name such as 'javascript:...' a relative path.
    return quote(rel.replace(os.sep, "/"), safe="/")


def _png_size(data: bytes) -> tuple[int, int] | None:
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    return None


def image(folder: Path, rel: str, page_dir: Path, embed: bool) -> dict:
    """One camera image: its label, URL (or data URL) and size, so lazy loading keeps the layout still."""
    m = _CAMERA.search(rel)
    camera = m.group(1) if m else Path(rel).stem
    path = (folder / rel)
    inside = os.path.realpath(path).startswith(os.path.realpath(folder) + os.sep)
    view = {"camera": camera, "rel": rel, "exists": False, "src": "", "full": "", "width": THUMB, "height": None}
    try:
        # Only regular files inside the record's folder are read, so a record cannot pull in other files.
        data = read_bytes(path, "an image", max_bytes=MAX_IMAGE_BYTES) if inside else None
    except BklvaError:
        data = None
    if data is None:
        return view
    size = _png_size(data)
    if size and size[0]:
        view["height"] = round(THUMB * size[1] / size[0])
    if embed:
        mime = _MIME.get(path.suffix.lower(), "application/octet-stream")
        view["src"] = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
    else:
        view["src"] = view["full"] = href(path, page_dir)
    view["exists"] = True
    return view


def draw_detections(folder: Path, rel: str, perception: dict | None) -> str:
    """The image with a model detector's masks (tinted) and points (circles, rejected ones as crosses)
    drawn on it, written beside it as ``<name>_points.png``; ``rel`` itself where there is nothing to draw."""
    if not perception:
        return rel
    m = _CAMERA.search(rel)
    camera = m.group(1) if m else Path(rel).stem
    sights = [(d, s) for d in perception.get("detections", []) for s in d.get("sightings", []) if s.get("camera") == camera]
    rejected = [r for r in perception.get("rejected", []) if r.get("camera") == camera and "u" in r]
    if not sights and not rejected:
        return rel
    path = folder / rel
    if not os.path.realpath(path).startswith(os.path.realpath(folder) + os.sep):
        return rel
    try:
        with Image.open(io.BytesIO(read_bytes(path, "an image", max_bytes=MAX_IMAGE_BYTES))) as im:
            rgb = np.asarray(im.convert("RGB")).copy()
        h, w = rgb.shape[:2]
        for _, sg in sights:
            mask = decode_mask(sg.get("box", (0, 0, 0, 0)), sg.get("rle", ()), (h, w))
            rgb[mask] = (0.5 * rgb[mask] + 0.5 * np.array([40, 220, 255])).astype(np.uint8)
        out = Image.fromarray(rgb)
        pen = ImageDraw.Draw(out)
        for d, sg in sights:
            u, v = float(sg["u"]), float(sg["v"])
            pen.ellipse((u - 4, v - 4, u + 4, v + 4), outline=(255, 255, 0), width=2)
            pen.text((u + 5, v - 6), str(d.get("object") or d.get("type", "")), fill=(255, 255, 0))
        for r in rejected:
            u, v = float(r["u"]), float(r["v"])
            pen.line((u - 4, v - 4, u + 4, v + 4), fill=(255, 40, 40), width=2)
            pen.line((u - 4, v + 4, u + 4, v - 4), fill=(255, 40, 40), width=2)
        new = str(Path(rel).with_name(Path(rel).stem + "_points.png"))
        buf = io.BytesIO()
        out.save(buf, format="png")
        write_inside(folder, new, buf.getvalue(), "the image with detections")  # never through a link
        return new
    except (OSError, ValueError, KeyError, TypeError, BklvaError):
        return rel  # an image or a record it cannot read is shown as it is


def _plan_item(text: str) -> tuple[str, str | None]:
    """'(act ...) [expect true]' -> ('(act ...)', 'true')."""
    m = re.match(r"^(.*?)\s*\[expect (\w+)\]$", text)
    return (m.group(1), m.group(2)) if m else (text, None)


def plan_gaps(steps: list[dict], replans: list[str] | None) -> tuple[dict[int, list[str]], list[int]]:
    """Why a new plan is in force at a step: the summary's replan reasons placed between steps.

    Returns ({step: reasons}, steps with a new plan). Step records say why a replan was
    needed after them; reasons raised between steps (a precondition not known, no plan)
    appear only in the summary, so each goes to the first plan change it can explain.
    """
    new = []
    for i, s in enumerate(steps):
        prev = steps[i - 1] if i else None
        if prev is None or prev["replan"] or prev["plan"][1:] != s["plan"]:
            new.append(s["n"])
    gaps: dict[int, list[str]] = {steps[0]["n"] if steps else 1: ["initial plan"]}
    after = {s["n"]: s["n"] + 1 for s in steps}  # the gap a step's own replan opens
    triggers = [(s["n"], s["replan"]) for s in steps if s["replan"]]
    if replans is None:  # no summary: only the steps' own reasons are known
        for n, why in triggers:
            gaps.setdefault(after[n], []).append(why)
        return gaps, new
    unexplained = [n for n in new if n not in {after[m] for m, _ in triggers} and n != new[0]]
    cur = steps[0]["n"] if steps else 1
    q = 0
    for why in replans:
        if q < len(triggers) and why == triggers[q][1]:
            cur = after[triggers[q][0]]
            q += 1
        elif not why.startswith("no plan"):
            # A fresh reason between steps: it explains the next plan change no step explains,
            # if one comes before the next step that asks for a replan itself.
            limit = triggers[q][0] if q < len(triggers) else float("inf")
            later = [n for n in unexplained if cur < n <= limit]
            if later:
                cur = later[0]
                unexplained.remove(cur)
        # "no plan ...; asked again" follows the planner call before it, in the same gap.
        gaps.setdefault(cur, []).append(why)
    return gaps, new


def build_view(folder: Path, record: dict, page_dir: Path, embed: bool) -> dict:
    """Everything the episode template shows, precomputed so the template stays simple."""
    header, summary, initial, steps = record["header"], record["summary"], record["initial"], record["steps"]
    objects = list(initial["objects"]) if initial else []
    known_names = {o["name"] for o in objects}
    for s in steps:
        details = {o["name"]: o for o in s.get("new_object_details", [])}
        for name in s["new_objects"]:
            if name not in known_names:
                o = details.get(name, {})
                objects.append({"name": name, "type": o.get("type", ""), "description": o.get("description", ""),
                                "position": o.get("position"), "discovered_at": s["n"]})
                known_names.add(name)

    gaps, new_plans = plan_gaps(steps, summary.get("replans") if summary else None)
    last = steps[-1]["n"] if steps else 0
    kt = set(initial["known_true"]) if initial else set()
    kf = set(initial["known_false"]) if initial else set()
    plan_start: list[str] = []
    start_at = 1
    step_views = []
    for s in steps:
        b = s["belief"]
        now_t = set(b["known_true"]) if b else set(kt)
        now_f = set(b["known_false"]) if b else set(kf)
        # Record deltas are against the belief at the step's start; the diff against the last
        # recorded belief also catches changes made between steps (asking the perceiver again).
        g_t = set(s["gained_true"]) | (now_t - kt)
        g_f = set(s["gained_false"]) | (now_f - kf)
        mentioned = {a for a, _, _ in s["answers"]} | kt | kf | ({s["sensed"]} if s["sensed"] else set())
        unknown = mentioned - now_t - now_f
        lost = (set(s["lost"]) | ((kt | kf) - (now_t | now_f))) & unknown
        if s["n"] in new_plans:
            plan_start, start_at = s["plan"], s["n"]
        offset = s["n"] - start_at
        if plan_start[offset:] != s["plan"]:  # a plan change the record does not explain; show it fresh
            plan_start, start_at, offset = s["plan"], s["n"], 0
        step_views.append({
            **s,
            "images": [image(folder, draw_detections(folder, r, s.get("perception")), page_dir, embed)
                       for r in s["images"]],
            "sense": None if not s["sensed"] else {
                "atom": s["sensed"], "value": s["sensed_value"], "expected": s["expected"],
                "match": s["sensed_value"] is not None and s["sensed_value"] == s["expected"]},
            "answers": _answers(s["answers"], now_t, now_f),
            "belief": _belief(now_t, now_f, unknown, g_t, g_f, lost, set(s["new_objects"])),
            "objects": [{"name": n, "new": n in s["new_objects"]} for n in (b["objects"] if b else [])],
            "changes": {"gained_true": sorted(g_t), "gained_false": sorted(g_f), "lost": sorted(lost)},
            "plan_view": {
                "new": s["n"] in new_plans, "reasons": gaps.get(s["n"], []), "position": offset + 1,
                "next": _plan_item(plan_start[offset + 1])[0] if offset + 1 < len(plan_start) else None,
                "actions": [{"action": a, "expect": e,
                             "state": "done" if i < offset else "now" if i == offset else "todo"}
                            for i, (a, e) in enumerate(map(_plan_item, plan_start))]},
        })
        kt, kf = now_t, now_f

    init_view = None
    if initial:
        it, ifa = set(initial["known_true"]), set(initial["known_false"])
        init_view = {
            "images": [image(folder, draw_detections(folder, r, initial.get("perception")), page_dir, embed)
                       for r in initial["images"]],
            "visible": initial["visible"],
            "answers": _answers(initial["answers"], it, ifa),
            "belief": _belief(it, ifa, {a for a, _, _ in initial["answers"]} - it - ifa, set(), set(), set(), set()),
        }
    cameras = sorted({im["camera"] for sv in step_views for im in sv["images"]})
    return {
        "header": _header(header, summary), "summary": _summary(summary), "cameras": cameras,
        "notes": list(record.get("notes") or []),
        "initial": init_view, "steps": step_views, "objects": objects,
        "goal_pretty": pretty_formula(header.get("goal") or ""),
        "goal_formula_pretty": pretty_formula(header.get("goal_formula") or ""),
        "end_reasons": gaps.get(last + 1, []) if steps else [r for k, v in gaps.items() for r in v if r != "initial plan"],
        "model_calls": _model_calls((summary or {}).get("model_calls")),
        "model_log": _model_log((summary or {}).get("model_log")),
        "index": [{"n": s["n"], "replan": bool(s["replan"]), "sense": bool(s["sensed"]),
                   "mismatch": bool(s["sensed"]) and s["sensed_value"] != s["expected"],
                   "contradiction": bool(s["contradictions"]), "illegal": not s["legal"],
                   "new_objects": bool(s["new_objects"]), "action": s["action"]} for s in steps],
    }


def _header(h: dict, summary: dict | None) -> dict:
    """Every header field the page reads, present (a record from an older writer may lack some)."""
    keys = ("task", "seed", "goal_text", "goal", "perceiver", "environment", "max_steps", "goal_translated_from",
            "goal_formula")
    out = {k: h.get(k) for k in keys}
    out["task"] = out["task"] or (summary or {}).get("task")
    out["sizes"] = h.get("sizes") or (summary or {}).get("sizes") or {}
    if not isinstance(out["sizes"], dict):
        out["sizes"] = {}
    noise = h.get("noise") or {}
    if noise.get("wrong") or noise.get("abstain"):
        out["noise_text"] = f"noise: wrong answers {noise.get('wrong', 0)}, abstentions {noise.get('abstain', 0)}"
    else:
        out["noise_text"] = "no noise" if noise else "noise not recorded"
    return out


def _summary(s: dict | None) -> dict | None:
    if s is None:
        return None
    keys = ("success", "reason", "executed", "optimal", "spl", "planner_calls", "planning_seconds", "wall_seconds")
    out = {k: s.get(k) for k in keys}
    out["replans"] = s.get("replans") or []
    return out


def _model_calls(mc: dict | None) -> dict | None:
    if not mc:
        return None
    keys = ("calls", "cache_hits", "input_tokens", "output_tokens", "latency_seconds", "retries", "failures")
    # The known counters first, in a fixed order; anything a newer writer adds follows.
    return {**{k: mc.get(k) for k in keys}, **{k: v for k, v in mc.items() if k not in keys}}


def _model_log(log) -> list[dict]:
    if not isinstance(log, list):
        return []
    keys = ("questions", "sample", "attempt", "complete", "cached", "reply", "error")
    return [{k: e.get(k) for k in keys} for e in log if isinstance(e, dict)]


def _answers(answers, kt: set, kf: set) -> list[dict]:
    out = []
    for atom, value, why in answers:
        held = True if atom in kt else False if atom in kf else None
        # An answer the belief did not follow (outvoted, or overruled) is worth a second look.
        out.append({"atom": atom, "value": value, "explanation": why, "overruled": held is not None and held != value})
    return out


def _belief(kt, kf, unknown, g_t, g_f, lost, new_objects) -> dict:
    def mark(atoms, gained):
        rows = []
        for a in sorted(atoms):
            args = set(a.strip("()").split()[1:])
            rows.append({"atom": a, "changed": a in gained, "new_object": bool(args & new_objects)})
        return rows

    return {"true": mark(kt, g_t), "false": mark(kf, g_f), "unknown": mark(unknown, lost),
            "counts": (len(kt), len(kf), len(unknown))}


def pretty_formula(text: str, width: int = 88) -> str:
    """An s-expression over several indented lines when it does not fit on one."""
    tokens = re.findall(r"\(|\)|[^\s()]+", text)
    if not tokens or len(text) <= width:
        return text
    pos = 0

    def parse():
        nonlocal pos
        tok = tokens[pos]
        pos += 1
        if tok != "(":
            return tok
        items = []
        while pos < len(tokens) and tokens[pos] != ")":
            items.append(parse())
        pos += 1
        return items

    def flat(node) -> str:
        return node if isinstance(node, str) else "(" + " ".join(flat(n) for n in node) + ")"

    def show(node, indent: int) -> str:
        one = flat(node)
        if isinstance(node, str) or indent + len(one) <= width or not node:
            return one
        head = flat(node[0])
        # Quantifiers keep their variable list on the head line.
        rest = node[1:]
        if head in ("forall", "exists") and rest:
            head, rest = f"{head} {flat(rest[0])}", rest[1:]
        pad = " " * (indent + 2)
        return "(" + head + "".join("\n" + pad + show(n, indent + 2) for n in rest) + ")"

    try:
        tree = parse()
    except (IndexError, RecursionError):
        return text  # unbalanced or absurdly deep: show it as written
    try:
        return show(tree, 0) if pos >= len(tokens) else text
    except RecursionError:
        return text
