"""Episode records written as they happen: one JSON line per step, images beside them.

``RUN_DIR/episode.jsonl`` starts with an ``episode`` line (task, seed, goal,
perceiver, ...), then an ``initial`` line, one ``step`` line per executed
action, and a ``summary`` line when the episode ends. Each line is flushed when
written, so a crash loses nothing already done. Camera images go to
``RUN_DIR/images/stepNNN_<camera>.png``.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
from pathlib import Path

import numpy as np
from PIL import Image

from bklva.errors import BklvaError
from bklva.outputs import check_name, check_output_dir, folder_lock, prepare_output_dir, read_json_lines

# What an episode record consists of; ``--overwrite`` removes exactly these.
EPISODE_FILE = "episode.jsonl"
EPISODE_OWNED = ("images", "report.html")


def _png(path: Path, rgb: np.ndarray) -> None:
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(path, optimize=False)


def check_episode_dir(out_dir: str | Path, *, overwrite: bool = False) -> Path:
    """Refuse a folder that already holds something, unless ``overwrite`` and it is an earlier episode record."""
    return check_output_dir(out_dir, overwrite=overwrite, owned=EPISODE_OWNED, marker=EPISODE_FILE,
                            what="the episode record")


class EpisodeWriter:
    """Writes ``episode.jsonl`` and the images into a folder that is empty (or, with ``overwrite``, emptied
    of an earlier episode record: its ``episode.jsonl``, ``images/`` and ``report.html``)."""

    def __init__(self, out_dir: str | Path, header: dict, *, images: bool = True, overwrite: bool = False):
        self._made = not Path(out_dir).exists()
        check_episode_dir(out_dir, overwrite=overwrite)
        # One writer per record: the folder is locked before an earlier record in it is cleared,
        # so a second 'bklva run --out' into it is refused rather than mixed with this one.
        self._lock = contextlib.ExitStack()
        try:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            self._lock.enter_context(folder_lock(out_dir, "the episode folder"))
            self.dir = prepare_output_dir(out_dir, overwrite=overwrite, owned=EPISODE_OWNED, marker=EPISODE_FILE,
                                          what="the episode record")
        except BaseException as exc:
            self._lock.close()
            if self._made:
                with contextlib.suppress(OSError):
                    Path(out_dir).rmdir()
            if isinstance(exc, OSError):
                raise BklvaError(f"cannot write the episode record: {exc.strerror or exc}", path=str(out_dir)) from None
            raise
        self._fh = None
        try:
            (self.dir / "images").mkdir(parents=True, exist_ok=True)
            self._fh = open(self.dir / EPISODE_FILE, "x", encoding="utf-8")
        except OSError as exc:
            self._fail(exc)
        self.images = images
        self._line({"type": "episode", **header})

    def _fail(self, exc: OSError) -> None:
        """A write failed (a full disk, a removed folder): remove what this record wrote, say so once."""
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                pass  # the close flushes what could not be written; it is removed below anyway
        for p in (self.dir / EPISODE_FILE, self.dir / "images"):
            if p.is_symlink() or p.is_file():
                p.unlink(missing_ok=True)
            elif p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
        if self._made:
            with contextlib.suppress(OSError):
                self.dir.rmdir()  # the folder this record made, if nothing else has come into it
        self._lock.close()
        raise BklvaError(f"cannot write the episode record: {exc.strerror or exc}; the partial record was removed",
                         path=str(self.dir)) from None

    def _line(self, doc: dict) -> None:
        try:
            self._fh.write(json.dumps(doc, default=str) + "\n")
            self._fh.flush()
        except OSError as exc:
            self._fail(exc)

    def _save_images(self, step: int, obs) -> list[str]:
        if not self.images:
            return []
        out = []
        try:
            for cam in obs.cameras:
                rel = f"images/step{step:03d}_{check_name(cam.name, 'a camera name')}.png"
                _png(self.dir / rel, cam.rgb)
                out.append(rel)
        except OSError as exc:
            self._fail(exc)
        return out

    def start(self, initial: dict, obs, belief) -> None:
        self._line({"type": "initial", **initial, "images": self._save_images(0, obs)})

    def step(self, record, obs, belief) -> None:
        found = [{"name": o.name, "type": getattr(o, "type", ""), "description": getattr(o, "description", ""),
                  "position": getattr(o, "position", None)} for o in belief.objects if o.name in record.new_objects]
        self._line({"type": "step", **record.as_record(), "images": self._save_images(record.step, obs),
                    "new_object_details": found,
                    "belief": {"objects": [o.name for o in belief.objects],
                               "known_true": sorted(map(str, belief.known_true)),
                               "known_false": sorted(map(str, belief.known_false))}})

    def end(self, episode) -> None:
        pass  # the caller writes the summary, which also holds the metrics

    def summary(self, doc: dict) -> None:
        self._line({"type": "summary", **doc})
        try:
            self._fh.close()
        except OSError as exc:
            self._fail(exc)
        self._lock.close()


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# The fields of a row of results.jsonl that the tables read: name -> (what it must be, test).
RESULT_FIELDS: dict[str, tuple[str, object]] = {
    "key": ("a string", lambda v: isinstance(v, str) and v != ""),
    "task": ("a string", lambda v: isinstance(v, str) and v != ""),
    "method": ("a string", lambda v: isinstance(v, str) and v != ""),
    "seed": ("a whole number of at least 0", lambda v: _is_int(v) and v >= 0),
    "noise_wrong": ("a probability", lambda v: _is_number(v) and 0 <= v <= 1),
    "success": ("true or false", lambda v: isinstance(v, bool)),
    "reason": ("a string", lambda v: isinstance(v, str)),
    "executed": ("a whole number of at least 0", lambda v: _is_int(v) and v >= 0),
    "spl": ("a number in [0, 1] or null", lambda v: v is None or (_is_number(v) and 0 <= v <= 1)),
    "optimal": ("a whole number or null", lambda v: v is None or (_is_int(v) and v >= 0)),
}
# Fields a row may lack (older rows), but that must have their kind where present.
RESULT_OPTIONAL: dict[str, tuple[str, object]] = {
    "settings": ("an object", lambda v: isinstance(v, dict)),
    "episode_dir": ("a string or null", lambda v: v is None or isinstance(v, str)),
    "lucky": ("true, false or null", lambda v: v is None or isinstance(v, bool)),
    "looks_again": ("a whole number or null", lambda v: v is None or (_is_int(v) and v >= 0)),
    "model_calls": ("an object of numbers or null", lambda v: v is None or (
        isinstance(v, dict) and all(_is_number(x) for x in v.values()))),
}


def result_row_problem(row) -> str | None:
    """Why ``row`` (one line of results.jsonl, parsed) is not a whole result row, or None if it is."""
    if not isinstance(row, dict):
        return f"expected a JSON object, found {type(row).__name__}"
    for name, (want, ok) in RESULT_FIELDS.items():
        if name not in row:
            return f"field {name!r} is missing"
        if not ok(row[name]):
            return f"field {name!r} should be {want}, found {_short_value(row[name])}"
    for name, (want, ok) in RESULT_OPTIONAL.items():
        if name in row and not ok(row[name]):
            return f"field {name!r} should be {want}, found {_short_value(row[name])}"
    return None


def _short_value(v) -> str:
    text = json.dumps(v, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


class Tee:
    """Several observers of one episode."""

    def __init__(self, *observers):
        self.observers = [o for o in observers if o is not None]

    def start(self, *a) -> None:
        for o in self.observers:
            o.start(*a)

    def step(self, *a) -> None:
        for o in self.observers:
            o.step(*a)

    def end(self, *a) -> None:
        for o in self.observers:
            o.end(*a)


def read_episode(path: str | Path) -> list[dict]:
    """The lines of an ``episode.jsonl`` (a folder or the file itself)."""
    p = Path(path)
    if p.is_dir():
        p = p / "episode.jsonl"
    out = []
    for _i, _line, doc in read_json_lines(p, "the episode record"):
        if isinstance(doc, BklvaError):
            raise doc
        out.append(doc)
    return out
