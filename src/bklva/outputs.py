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

Inside an output folder nothing is written through a link: :func:`inside` gives the
path of a file in the folder, refusing a name that is not one plain file name
(:func:`check_name`: no ``..``, no ``/``, not too long) and any symlink on the way, so
a link planted in ``eval --out`` or ``compile --out`` cannot send a write elsewhere.
:func:`folder_lock` takes a lock on an output folder (``flock`` on the folder itself,
so no lock file is left behind): a second bklva writing into the same folder is
refused with one line instead of both writing. :func:`staged_folder` builds a whole
folder beside its target and moves it into place at the end, so a full disk or an
error leaves the old folder (or none), never half a new one.

Reading: every file bklva did not just write itself is read through
:func:`read_bytes` / :func:`read_text` (only regular files: a FIFO would block
forever, a device never end; at most ``max_bytes``) and its JSON through
:func:`parse_json` / :func:`read_json` (nesting at most ``MAX_JSON_DEPTH`` deep,
checked before parsing), YAML through :func:`parse_yaml` (size, nesting and alias
limits). Every failure is one BklvaError with the file (and line).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from bklva.errors import BklvaError


MAX_NAME_BYTES = 255  # what Linux, macOS and Windows file systems allow in one name
MAX_JSON_DEPTH = 100  # as for PDDL's parentheses; bklva's own records nest at most 6 deep
MAX_INPUT_BYTES = 2**30  # no record, index or cache file of bklva comes near 1 GiB
MAX_DATASET_BYTES = 64 * 1024 * 1024  # a RISE index or a reference transition system (the largest published: about 4 MB)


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
    try:
        return _output_file(raw, what, follow_symlinks)
    except OSError as exc:  # a name too long for the file system, a loop of links, ...
        raise BklvaError(f"cannot write {what}: {exc.strerror or exc}", path=_short(raw)) from None


def check_path_names(path: str | os.PathLike, problem: str = "cannot use the path") -> Path:
    """``path`` as a Path if no name in it is longer than a file system allows; else a BklvaError."""
    raw = os.fspath(path)
    if not raw.strip():
        raise BklvaError(f"{problem}: the path is empty")
    for part in Path(raw).parts:
        if len(os.fsencode(part)) > MAX_NAME_BYTES:
            raise BklvaError(f"{problem}: a name in the path is {len(os.fsencode(part)):,} bytes long, "
                             f"more than a file system allows ({MAX_NAME_BYTES})", path=_short(raw))
    return Path(raw)


def _short(raw: str, most: int = 200) -> str:
    """A path as an error line shows it: a name of thousands of characters is cut in the middle."""
    return raw if len(raw) <= most else f"{raw[:most // 2]}...{raw[-most // 2:]} ({len(raw):,} characters)"


def _output_file(raw: str, what: str, follow_symlinks: bool) -> Path:
    p = check_path_names(raw, f"cannot write {what}")
    if p.is_symlink() and follow_symlinks:
        p = Path(os.path.realpath(p))
    try:
        st = os.stat(p, follow_symlinks=follow_symlinks)
    except FileNotFoundError:
        st = None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise BklvaError(f"cannot write {what}: it is a folder", path=_short(raw))
        if not stat.S_ISREG(st.st_mode) and not stat.S_ISLNK(st.st_mode):
            raise BklvaError(f"cannot write {what}: not a regular file (a device, pipe or socket); "
                             "refusing to replace it", path=_short(raw))
    parent = p.parent
    if not parent.exists():
        raise BklvaError(f"cannot write {what}: folder {str(parent)!r} does not exist", path=_short(raw))
    if not parent.is_dir():
        raise BklvaError(f"cannot write {what}: {str(parent)!r} is not a folder", path=_short(raw))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BklvaError(f"cannot write {what}: no permission to write in folder {str(parent)!r}", path=_short(raw))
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
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name[:80]}.", suffix=".tmp")
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror}", path=_short(os.fspath(path))) from None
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
    d = check_path_names(folder, f"cannot write {what}")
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


# ---------------------------------------------------------------- names and paths inside an output folder

_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def check_name(name, what: str = "a name") -> str:
    """``name`` if it can be one file or folder name inside an output folder, else a BklvaError.

    For every id read from a file and used as a path part (a RISE state id, an episode key,
    an object name): not empty, not ``.`` or ``..``, no ``/``, ``\\``, NUL or control
    character, at most ``MAX_NAME_BYTES`` bytes.
    """
    if not isinstance(name, str) or not name:
        raise BklvaError(f"{what} {name!r} cannot name a file: it is empty or not text")
    if name in (".", "..") or "/" in name or "\\" in name or _CONTROL.search(name):
        raise BklvaError(f"{what} {name!r} cannot name a file: it must be one plain name "
                         "(no '/', '\\', '..' or control characters)")
    if len(os.fsencode(name)) > MAX_NAME_BYTES:
        raise BklvaError(f"{what} {_short(name, 60)!r} cannot name a file: longer than {MAX_NAME_BYTES} bytes")
    return name


def inside(folder: str | os.PathLike, rel: str | os.PathLike, what: str = "the output") -> Path:
    """``folder/rel`` for a write that must stay in ``folder``; a BklvaError if it would not.

    Every part of ``rel`` must be a plain name (:func:`check_name`) and no existing part
    below ``folder`` may be a symbolic link (a link planted there could send the write
    anywhere). ``folder`` itself may be a link: that is where the user put it.
    """
    check_path_names(folder, f"cannot write {what}")
    rel_path = Path(rel)
    if rel_path.is_absolute():
        raise BklvaError(f"cannot write {what}: {str(rel)!r} is not a path inside the folder", path=str(folder))
    p = Path(folder)
    for part in rel_path.parts:
        check_name(part, "a path part")
        p = p / part
        if p.is_symlink():
            raise BklvaError(f"cannot write {what}: it is a symbolic link, and bklva writes nothing through a link "
                             "inside its output folder; remove the link", path=str(p))
    return p


def write_inside(folder: str | os.PathLike, rel: str | os.PathLike, data: str | bytes, what: str = "the output") -> Path:
    """:func:`write_atomic` of ``folder/rel``, checked by :func:`inside` (no link followed, no '..')."""
    return write_atomic(inside(folder, rel, what), data, what, follow_symlinks=False)


def open_append(folder: str | os.PathLike, rel: str, what: str = "the output"):
    """``folder/rel`` opened to append text (created if missing), never through a link; a BklvaError otherwise."""
    p = inside(folder, rel, what)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror}", path=str(p)) from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise BklvaError(f"cannot write {what}: not a regular file", path=str(p))
    return os.fdopen(fd, "a", encoding="utf-8")


@contextlib.contextmanager
def appending(folder: str | os.PathLike, rel: str, what: str = "the output") -> Iterator:
    """:func:`open_append` for a ``with`` block; closing after a failed write (a full disk) cannot
    hide the error the block raised with a second one."""
    fh = open_append(folder, rel, what)
    try:
        yield fh
    except BaseException:
        with contextlib.suppress(OSError):
            fh.close()
        raise
    try:
        fh.close()
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror or exc}", path=str(Path(folder) / rel)) from None


# ---------------------------------------------------------------- one writer per folder; whole folders at once

@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, what: str = "this folder") -> Iterator[Path]:
    """Hold an exclusive lock on an existing output folder while the block runs.

    The lock is ``flock`` on the folder itself (no lock file to leave behind; released when
    the process ends, however it ends). A second bklva writing into the same folder is
    refused at once with one line, never left to write beside the first.
    """
    d = Path(folder)
    try:
        fd = os.open(d, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise BklvaError(f"cannot use {what}: {exc.strerror}", path=str(d)) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BklvaError("another bklva is writing into this folder now; wait for it to end, "
                             "or choose another folder", path=str(d)) from None
        except OSError as exc:
            if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                raise BklvaError(f"cannot lock {what}: {exc.strerror}", path=str(d)) from None
            # A file system without locks (some network mounts): nothing more can be done here.
        yield d
    finally:
        os.close(fd)


@contextlib.contextmanager
def locked_folder(folder: str | os.PathLike, what: str = "the output folder") -> Iterator[Path]:
    """:func:`folder_lock` on ``folder``, made first if missing (and removed again if it is still
    empty when the block ends: a refused or failed write leaves no empty folder behind)."""
    d = check_path_names(folder, f"cannot write {what}")
    made = not d.exists() and not d.is_symlink()
    if made:
        try:
            d.mkdir(parents=True)
        except OSError as exc:
            raise BklvaError(f"cannot create {what}: {exc.strerror or exc}", path=_short(str(d))) from None
    elif not d.is_dir():
        raise BklvaError(f"cannot write {what}: it exists and is not a folder", path=_short(str(d)))
    try:
        with folder_lock(d, what):
            yield d
    finally:
        if made:
            with contextlib.suppress(OSError):
                d.rmdir()  # only if nothing was written into it


@contextlib.contextmanager
def staged_folder(target: str | os.PathLike, what: str = "the folder") -> Iterator[Path]:
    """Build a folder in a temporary folder beside ``target``; it becomes ``target`` when the block ends.

    Whatever ``target`` held before (the caller has checked that it may be replaced) is
    replaced in one step at the end; an error in the block, or a full disk, removes the
    temporary folder and leaves ``target`` as it was. OSErrors become one BklvaError.
    Use it for outputs that are a whole folder (``rise export``, ``rise new``).
    """
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name[:80]}.", suffix=".partial", dir=target.parent))
        os.chmod(tmp, 0o777 & ~_umask())
    except OSError as exc:
        raise BklvaError(f"cannot write {what}: {exc.strerror or exc}", path=_short(str(target))) from None
    try:
        yield tmp
        if target.is_symlink():
            raise BklvaError(f"cannot write {what}: it is a symbolic link; refusing to replace it", path=str(target))
        if target.exists():
            old = target.parent / f"{tmp.name[:-len('.partial')]}.old"
            os.rename(target, old)
            os.rename(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise BklvaError(f"cannot write {what}: {exc.strerror or exc}", path=str(target)) from None
        raise


# ---------------------------------------------------------------- reading what bklva did not just write

def _open_regular(path: str | os.PathLike, what: str) -> int:
    """A descriptor of ``path`` opened for reading, if it is a regular file (never blocks on a FIFO)."""
    raw = os.fspath(path)
    try:
        fd = os.open(raw, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise BklvaError(f"cannot read {what}: no such file", path=_short(raw)) from None
    except OSError as exc:
        raise BklvaError(f"cannot read {what}: {exc.strerror or exc}", path=_short(raw)) from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = "a folder" if stat.S_ISDIR(mode) else "not a regular file (a device, pipe or socket)"
        raise BklvaError(f"cannot read {what}: it is {kind}", path=_short(raw))
    fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    return fd


def read_bytes(path: str | os.PathLike, what: str = "the file", *, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; a BklvaError for anything else."""
    fd = _open_regular(path, what)
    try:
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise BklvaError(f"cannot read {what}: {exc.strerror or exc}", path=_short(os.fspath(path))) from None
    if len(data) > max_bytes:
        raise BklvaError(f"cannot read {what}: larger than {max_bytes:,} bytes", path=_short(os.fspath(path)))
    return data


def decode_text(data: bytes, path: str | None = None) -> str:
    """UTF-8 text, or a BklvaError with the line of the first byte that is not."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BklvaError("not UTF-8 text", path=path, line=data.count(b"\n", 0, exc.start) + 1) from None


def read_text(path: str | os.PathLike, what: str = "the file", *, max_bytes: int = MAX_INPUT_BYTES) -> str:
    """:func:`read_bytes`, decoded as UTF-8."""
    return decode_text(read_bytes(path, what, max_bytes=max_bytes), _short(os.fspath(path)))


# A JSON string (escapes included), found by the regular-expression engine in C: what is left
# has brackets only where they nest. Written here because the json module has no depth limit
# of its own (it raises RecursionError, or worse, deep inside).
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
# ASCII other than brackets deleted, braces made brackets (what is left outside strings in valid
# JSON is ASCII; anything else makes the parser fail at once).
_BRACKETS_ONLY = {c: None for c in range(128) if chr(c) not in "[]{}"} | {ord("{"): "[", ord("}"): "]"}


def json_depth(text: str, limit: int = MAX_JSON_DEPTH) -> int:
    """How deep the arrays and objects of a JSON text nest, counted up to ``limit + 1`` (a text
    with at most ``limit`` brackets is not scanned: its bracket count, a bound, is returned).

    Strings are cut out, then the innermost empty pairs removed pass by pass (each pass
    in C): the passes are the depth, at most ``limit + 1`` of them, whatever the text.
    """
    if text.count("[") + text.count("{") <= limit:
        return min(limit, text.count("[") + text.count("{"))  # cannot nest deeper than that
    brackets = _JSON_STRING.sub("", text).translate(_BRACKETS_ONLY)
    depth = 0
    while brackets and depth <= limit:
        fewer = brackets.replace("[]", "")
        if fewer == brackets:
            break  # unbalanced: the parser says where
        brackets, depth = fewer, depth + 1
    return depth


def parse_json(text: str | bytes, *, path: str | None = None, line: int | None = None,
               max_depth: int = MAX_JSON_DEPTH, problem: str = "not valid JSON") -> Any:
    """``json.loads`` with nesting bounded by ``max_depth``; every failure one BklvaError (``problem: why``)."""
    if isinstance(text, bytes):
        text = decode_text(text, path)
    if json_depth(text, max_depth) > max_depth:
        raise BklvaError(f"{problem}: arrays and objects nested more than {max_depth} deep", path=path, line=line)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise BklvaError(f"{problem}: {exc.msg}", path=path, line=line if line is not None else exc.lineno) from None
    except (ValueError, RecursionError) as exc:  # an integer of more than 4300 digits, say
        raise BklvaError(f"{problem}: {_short(str(exc), 120)}", path=path, line=line) from None


def read_json(path: str | os.PathLike, what: str = "the file", *, max_bytes: int = MAX_INPUT_BYTES,
              max_depth: int = MAX_JSON_DEPTH) -> Any:
    """A JSON file bklva did not just write: :func:`read_text`, then :func:`parse_json`."""
    return parse_json(read_text(path, what, max_bytes=max_bytes), path=_short(os.fspath(path)), max_depth=max_depth)


def read_json_lines(path: str | os.PathLike, what: str = "the file", *,
                    max_bytes: int = MAX_INPUT_BYTES) -> Iterator[tuple[int, str, Any]]:
    """``(line number, line, value or BklvaError)`` for every non-blank line of a JSON-lines file.

    A line that does not parse is given as its BklvaError (with file and line), for the
    caller to decide: a line cut by a kill is skipped, a bad line elsewhere refused.
    """
    shown = _short(os.fspath(path))
    text = read_text(path, what, max_bytes=max_bytes)
    for i, line in enumerate(text.splitlines(keepends=True), 1):
        if not line.strip():
            continue
        try:
            yield i, line, parse_json(line, path=shown, line=i, problem="not a JSON line")
        except BklvaError as exc:
            yield i, line, exc


def parse_yaml(text: str, *, path: str | None = None, what: str = "YAML", max_bytes: int = 1_000_000,
               max_depth: int = MAX_JSON_DEPTH, max_nodes: int = 100_000) -> Any:
    """YAML (safe tags only) with stated limits; every failure one BklvaError with file and line.

    Every YAML file bklva did not write itself (RISE reference datasets, Spot site files, ...)
    is read here. PyYAML's safe loader builds only plain data; what it lacks are bounds, checked
    on its node graph before any Python object is built from it: the text's size, the nesting
    depth, and the document's size with every alias expanded, so an alias bomb (a few hundred
    bytes that stand for a billion nodes) or a recursive alias is refused at once. libyaml's
    composer is used where PyYAML has it (several times faster on a reference dataset's 3 MB
    transition system). ``what`` names the file in messages: ``"the site file"``.
    """
    import yaml  # a core dependency, but loaded only when a YAML file is read (start-up time)

    if len(text) > max_bytes:
        raise BklvaError(f"{what} is larger than {max_bytes:,} characters; refused", path=path)
    loader_cls = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        node = yaml.compose(text, Loader=loader_cls)
        if node is None:
            return None
        _check_yaml_nodes(node, what, path, max_depth, max_nodes)
        loader = loader_cls("")
        try:
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        why = (getattr(exc, "problem", None) or getattr(exc, "reason", None) or str(exc) or type(exc).__name__)
        why = " ".join(str(why).split())  # one line, whatever the parser put in its message
        raise BklvaError(f"{what} is not valid YAML: {_short(why, 160)}", path=path,
                         line=None if mark is None else mark.line + 1) from None
    except RecursionError:
        raise BklvaError(f"{what} is nested too deeply", path=path) from None


def read_yaml(path: str | os.PathLike, what: str = "the file", *, max_bytes: int = MAX_INPUT_BYTES,
              max_nodes: int = 5_000_000) -> Any:
    """:func:`read_text` (a regular file, at most ``max_bytes``, UTF-8), then :func:`parse_yaml`."""
    shown = _short(os.fspath(path))
    text = read_text(path, what, max_bytes=max_bytes)
    return parse_yaml(text, path=shown, what=what, max_bytes=max_bytes, max_nodes=max_nodes)


def _yaml_children(node) -> list:
    if isinstance(node.value, list):
        return [x for item in node.value for x in (item if isinstance(item, tuple) else (item,))]
    return []


def _check_yaml_nodes(root, what: str, path: str | None, max_depth: int, max_nodes: int) -> None:
    """Refuse a node graph deeper than ``max_depth``, recursive, or whose expansion (every alias
    copied out) exceeds ``max_nodes``. Iterative (no recursion limit to hit), each shared node's
    size computed once."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[Any, int, bool]] = [(root, 1, False)]
    while stack:
        node, depth, done = stack.pop()
        key = id(node)
        children = _yaml_children(node)
        if done:
            on_path.discard(key)
            total = 1 + sum(size[id(c)] for c in children)
            if total > max_nodes:
                raise BklvaError(f"{what} expands to more than {max_nodes:,} nodes (aliases repeat the same "
                                 "content); refused", path=path)
            size[key] = total
            continue
        if key in size:
            continue
        line = node.start_mark.line + 1 if node.start_mark is not None else None
        if depth > max_depth:
            raise BklvaError(f"{what} is nested too deeply (more than {max_depth} levels)", path=path, line=line)
        on_path.add(key)
        stack.append((node, depth, True))
        for c in children:
            if id(c) in on_path:
                raise BklvaError(f"{what} holds a recursive alias (a node that contains itself); refused",
                                 path=path, line=line)
            if id(c) not in size:
                stack.append((c, depth + 1, False))
