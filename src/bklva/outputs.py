"""Writing the files users ask for without losing anything.

Every file bklva writes at a path a user names (``--json FILE``, ``compile --out``,
report pages, evaluation tables) goes through :func:`write_atomic`: the target is
checked first (a folder, a device, a pipe or a missing parent folder is refused with
one clear message), the text goes to a temporary file beside it, which then replaces
the target in one step, so a reader sees the old file or the new one, never half of
one, and a failure leaves no temporary file behind. A symlink is written through: the
file it points to is replaced, the link stays.

Folders that receive a record (``run --out DIR``) go through
:func:`prepare_output_dir`: a folder that already holds something is refused unless
the caller says to overwrite, and then only an earlier record's own files are removed,
after every check has passed.
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

from bklva.errors import BklvaError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def output_file(path: str | os.PathLike, what: str = "the output", *, follow_symlinks: bool = True) -> Path:
    """The file a write to ``path`` replaces, checked; raises a BklvaError that says why it cannot be written.

    Refused: an empty name, a folder, anything but a regular file (``/dev/full``, a pipe,
    a socket), a parent folder that does not exist or is not a folder or not writable.
    A missing parent is not created: a mistyped path should not grow folders.
    """
    raw = os.fspath(path)
    if not raw or raw.endswith(os.sep) or Path(raw).name in ("", ".", ".."):
        raise BklvaError(f"cannot write {what}: {raw!r} names a folder, not a file", path=raw or None)
    p = Path(raw)
    if p.is_symlink() and follow_symlinks:
        p = Path(os.path.realpath(p))
    try:
        st = os.stat(p, follow_symlinks=follow_symlinks)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror}", path=raw) from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise BklvaError(f"cannot write {what}: it is a folder", path=raw)
        if not stat.S_ISREG(st.st_mode) and not stat.S_ISLNK(st.st_mode):
            raise BklvaError(f"cannot write {what}: not a regular file (a device, pipe or socket); "
                             "refusing to replace it", path=raw)
    parent = p.parent
    if not parent.exists():
        raise BklvaError(f"cannot write {what}: folder {str(parent)!r} does not exist", path=raw)
    if not parent.is_dir():
        raise BklvaError(f"cannot write {what}: {str(parent)!r} is not a folder", path=raw)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BklvaError(f"cannot write {what}: no permission to write in folder {str(parent)!r}", path=raw)
    return p


def write_atomic(path: str | os.PathLike, data: str | bytes, what: str = "the output", *,
                 follow_symlinks: bool = True) -> Path:
    """Replace ``path`` with ``data`` in one step (checked by :func:`output_file`); returns the file written.

    ``follow_symlinks=False`` replaces a symlink at ``path`` itself instead of the file it
    points to (for files inside a folder whose writes must stay in it).
    """
    target = output_file(path, what, follow_symlinks=follow_symlinks)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror}", path=os.fspath(path)) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            mode = stat.S_IMODE(os.stat(target).st_mode)
        except OSError:
            mode = 0o666 & ~_umask()  # what open() would have made; mkstemp makes 0600
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise BklvaError(f"cannot write {what}: {exc.strerror or exc}", path=os.fspath(path)) from None
        raise
    return target


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one existing file (through links, hard links and '..')."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_output_dir(folder: str | os.PathLike, *, overwrite: bool, owned: Iterable[str], marker: str,
                     what: str = "the record") -> Path:
    """Check that ``folder`` can receive a new record; nothing is changed.

    An empty or missing folder is fine. A non-empty one needs ``overwrite``, and then it
    must hold ``marker`` (the earlier record's main file) or nothing but ``owned`` names,
    so a folder of other files is never cleared.
    """
    d = Path(folder)
    if d.exists() and not d.is_dir():
        raise BklvaError(f"cannot write {what}: it exists and is not a folder", path=str(d))
    if not d.is_dir():
        if d.parent.exists() and not d.parent.is_dir():
            raise BklvaError(f"cannot write {what}: {str(d.parent)!r} is not a folder", path=str(d))
        return d
    try:
        entries = sorted(p.name for p in d.iterdir())
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror}", path=str(d)) from None
    if not entries:
        return d
    if not overwrite:
        kind = "an earlier record" if marker in entries else "other files"
        raise BklvaError(f"folder is not empty (it holds {kind}); choose another folder, "
                         "or --overwrite (overwrite=True) to replace an earlier record", path=str(d))
    owned = set(owned) | {marker}
    if marker not in entries and not set(entries) <= owned:
        raise BklvaError(f"folder is not empty and holds no {marker}: it does not look like an earlier record, "
                         "refusing to clear it", path=str(d))
    return d


def prepare_output_dir(folder: str | os.PathLike, *, overwrite: bool, owned: Iterable[str], marker: str,
                       what: str = "the record") -> Path:
    """:func:`check_output_dir`, then remove the earlier record's own files and create the folder."""
    owned = tuple(owned)
    d = check_output_dir(folder, overwrite=overwrite, owned=owned, marker=marker, what=what)
    try:
        for name in (marker, *owned):
            p = d / name
            if p.is_symlink() or p.is_file():
                p.unlink()
            elif p.is_dir():
                shutil.rmtree(p)
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BklvaError(f"cannot prepare {what}: {exc.strerror or exc}", path=str(d)) from None
    return d
