"""Reading episode and evaluation records for the report, with file:line errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bklva.errors import BklvaError
from bklva.outputs import read_json_lines


def read_jsonl(path: Path, notes: list[str] | None = None) -> list[tuple[int, dict]]:
    """(line number, object) for every non-blank line; anything but a JSON object is an error.

    Except the last line when it has no newline and does not parse: a run killed while
    writing it leaves exactly that. It is skipped, and ``notes`` (when given) says so.
    Read through bklva.outputs' bounded reader: a regular file only, nesting bounded.
    """
    out = []
    lines = list(read_json_lines(path, "the record"))
    for i, line, doc in lines:
        if isinstance(doc, BklvaError):
            if (i, line) == lines[-1][:2] and not line.endswith("\n") and notes is not None:
                notes.append(f"{path}:{i}: the last line is incomplete (the run was probably killed while "
                             "writing it); the report shows everything before it")
                continue
            raise doc
        if not isinstance(doc, dict):
            raise BklvaError(f"expected a JSON object, found {type(doc).__name__}", path=str(path), line=i)
        out.append((i, doc))
    return out


class _Fields:
    """Typed access to one record line; a field of the wrong shape names the file and line."""

    def __init__(self, doc: dict, path: Path, line: int):
        self.doc, self.path, self.line = doc, path, line

    def _bad(self, key: str, want: str) -> BklvaError:
        found = type(self.doc.get(key)).__name__
        return BklvaError(f"field {key!r} should be {want}, found {found}", path=str(self.path), line=self.line)

    def text(self, key: str, default: str | None = None) -> str | None:
        v = self.doc.get(key, default)
        if v is None or isinstance(v, str):
            return v
        if isinstance(v, (int, float, bool)):
            return str(v)
        raise self._bad(key, "a string")

    def number(self, key: str) -> float | None:
        v = self.doc.get(key)
        if v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            return v
        raise self._bad(key, "a number")

    def flag(self, key: str) -> bool | None:
        v = self.doc.get(key)
        if v is None or isinstance(v, bool):
            return v
        raise self._bad(key, "true, false or null")

    def strings(self, key: str) -> list[str]:
        v = self.doc.get(key) or []
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise self._bad(key, "a list of strings")
        return v

    def answers(self, key: str = "answers") -> list[tuple[str, bool | None, str]]:
        v = self.doc.get(key) or []
        ok = isinstance(v, list) and all(
            isinstance(a, list) and len(a) == 3 and isinstance(a[0], str) and (a[1] is None or isinstance(a[1], bool))
            and (a[2] is None or isinstance(a[2], str)) for a in v)
        if not ok:
            raise self._bad(key, "a list of [atom, value, explanation]")
        return [(a[0], a[1], a[2] or "") for a in v]

    def obj(self, key: str) -> dict[str, Any]:
        v = self.doc.get(key) or {}
        if not isinstance(v, dict):
            raise self._bad(key, "an object")
        return v


def load_episode(folder: Path, notes: list[str] | None = None) -> dict:
    """The episode record as plain, validated data: header, initial, steps, summary, notes."""
    path = folder / "episode.jsonl"
    own: list[str] = []
    lines = read_jsonl(path, own)
    if notes is not None:
        notes.extend(own)
    if not lines:
        raise BklvaError("the episode record is empty", path=str(path))
    header: dict = {}
    summary: dict | None = None
    initial: dict | None = None
    steps: list[dict] = []
    for line, doc in lines:
        f = _Fields(doc, path, line)
        kind = doc.get("type")
        if kind == "episode":
            header = doc
            f.obj("sizes")
            f.obj("noise")
        elif kind == "initial":
            objects = doc.get("objects") or []
            if not isinstance(objects, list) or not all(isinstance(o, dict) for o in objects):
                raise f._bad("objects", "a list of objects")
            initial = {"visible": f.strings("visible"), "known_true": f.strings("known_true"),
                       "known_false": f.strings("known_false"), "answers": f.answers(), "images": f.strings("images"),
                       "objects": [_object(o, path, line) for o in objects],
                       "perception": doc.get("perception") if isinstance(doc.get("perception"), dict) else None}
        elif kind == "step":
            n = doc.get("step")
            if not isinstance(n, int) or isinstance(n, bool):
                raise f._bad("step", "an integer")
            belief = _Fields(f.obj("belief"), path, line)
            steps.append({
                "n": n, "line": line, "action": f.text("action", "") or "", "legal": f.flag("legal") is not False,
                "expected": f.flag("expected"), "sensed": f.text("sensed"), "sensed_value": f.flag("sensed_value"),
                "visible": f.strings("visible"), "answers": f.answers(), "new_objects": f.strings("new_objects"),
                "gained_true": f.strings("gained_true"), "gained_false": f.strings("gained_false"), "lost": f.strings("lost"),
                "contradictions": f.strings("contradictions"), "replan": f.text("replan"), "plan": f.strings("plan"),
                "seconds": f.number("seconds"), "images": f.strings("images"),
                # A model detector's points, masks and association decisions (drawn on the images).
                "perception": doc.get("perception") if isinstance(doc.get("perception"), dict) else None,
                "new_object_details": [_object(o, path, line) for o in (doc.get("new_object_details") or [])
                                       if isinstance(o, dict)],
                "belief": None if "belief" not in doc else {
                    "objects": belief.strings("objects"), "known_true": belief.strings("known_true"),
                    "known_false": belief.strings("known_false")},
            })
        elif kind == "summary":
            summary = doc
            f.strings("replans")
            f.obj("model_calls")
            for key in ("executed", "optimal", "spl", "planner_calls", "planning_seconds", "wall_seconds"):
                f.number(key)
        # Other line types are left for newer writers; the report shows what it knows.
    if not header and summary is None and not steps:
        raise BklvaError("no episode, step or summary line: is this an episode record?", path=str(path))
    return {"header": header, "initial": initial, "steps": steps, "summary": summary, "notes": own}


def _object(o: dict, path: Path, line: int) -> dict:
    f = _Fields(o, path, line)
    pos = o.get("position")
    if pos is not None and not (isinstance(pos, list) and all(isinstance(x, (int, float)) for x in pos)):
        pos = None  # a pose we cannot read is left out, not fatal
    return {"name": f.text("name", "?") or "?", "type": f.text("type", "") or "", "description": f.text("description", "") or "",
            "position": pos, "discovered_at": f.number("discovered_at") or 0}


def load_results(folder: Path, notes: list[str] | None = None) -> list[dict]:
    """The rows of an evaluation's ``results.jsonl``, each with its line number."""
    path = folder / "results.jsonl"
    rows = []
    for line, doc in read_jsonl(path, notes):
        f = _Fields(doc, path, line)
        for key in ("spl", "executed", "optimal", "noise_wrong", "seed"):
            f.number(key)
        for key in ("task", "method", "reason", "episode_dir"):
            f.text(key)
        f.flag("success")
        keys = ("task", "method", "seed", "noise_wrong", "success", "spl", "executed", "optimal", "reason", "episode_dir")
        rows.append({**{k: None for k in keys}, **doc, "_line": line})
    return rows
