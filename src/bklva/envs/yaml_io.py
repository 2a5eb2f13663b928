"""Reading YAML that bklva did not write itself (RISE reference datasets, Spot site files), bounded.

``load_yaml(path, what)`` is PyYAML's safe loader with limits that make a hostile or broken
file one ``BklvaError`` instead of a hang, a memory blow-up or a traceback:

- the file's size (``max_bytes``), read without ever reading more than that;
- strict UTF-8 (the error names the byte offset), and only what YAML allows in a stream;
- nesting depth (libyaml stops at 1000 levels; the pure-Python loader's recursion is caught);
- aliases: a node may be referenced by several aliases (PyYAML's ``yaml.dump`` writes them
  for shared objects), but the document *as expanded* may hold at most ``max_nodes`` nodes,
  and recursive aliases are refused - an "alias bomb" (a few hundred bytes that expand to
  billions of nodes) is refused before anything is built from it.

The bounds are checked on PyYAML's node graph (composed by libyaml when it is there, which
is several times faster), before any Python object is constructed. Why not another library:
PyYAML is what both formats' writers use, and its safe loader builds only plain data; what
it lacks is only these bounds.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from bklva.errors import BklvaError

MAX_BYTES = 64 * 1024 * 1024  # the reference's largest transition_system.yaml is about 4 MB
MAX_NODES = 5_000_000  # nodes of the document with every alias expanded
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_bounded(path: Path, what: str, max_bytes: int) -> bytes:
    """At most ``max_bytes`` of a regular file (a FIFO or a device is refused, never read)."""
    try:
        if not path.is_file():
            raise BklvaError(f"cannot read {what}: no such file" if not path.exists()
                             else f"cannot read {what}: not a regular file",
                             path=str(path))
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise BklvaError(f"cannot read {what}: {exc.strerror or exc}", path=str(path)) from None
    if len(data) > max_bytes:
        raise BklvaError(f"{what} is larger than {max_bytes:,} bytes; refused", path=str(path))
    return data


def load_yaml(path: str | Path, what: str, *, max_bytes: int = MAX_BYTES, max_nodes: int = MAX_NODES):
    """The data of one YAML document at ``path`` (None for an empty file); see the module docstring.

    ``what`` names the file in messages, as a noun phrase: ``"the site file"``.
    """
    path = Path(path)
    data = read_bounded(path, what, max_bytes)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BklvaError(f"{what} is not UTF-8 text (byte {exc.start} is {data[exc.start:exc.start + 1]!r})",
                         path=str(path)) from None
    return loads_yaml(text, what, path=str(path), max_nodes=max_nodes)


def loads_yaml(text: str, what: str, *, path: str | None = None, max_nodes: int = MAX_NODES):
    """``load_yaml`` on text already read."""
    try:
        node = yaml.compose(text, Loader=_LOADER)
        if node is None:
            return None
        _check_expansion(node, what, path, max_nodes)
        loader = _LOADER("")
        try:
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise BklvaError(f"{what} is not valid YAML: {_short(problem)}", path=path,
                         line=None if mark is None else mark.line + 1) from None
    except RecursionError:
        raise BklvaError(f"{what} is nested too deeply", path=path) from None


def _check_expansion(root, what: str, path: str | None, max_nodes: int) -> None:
    """Refuse a node graph whose expansion (every alias copied out) exceeds ``max_nodes``, or that is
    recursive. Iterative, with the size of each shared node computed once."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[object, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        children = _children(node)
        if done:
            on_path.discard(key)
            total = 1 + sum(size[id(c)] for c in children)
            if total > max_nodes:
                raise BklvaError(f"{what} expands to more than {max_nodes:,} nodes (aliases repeat the same "
                                 f"content); refused", path=path)
            size[key] = total
            continue
        if key in size:
            continue
        if key in on_path:
            raise BklvaError(f"{what} holds a recursive alias (a node that contains itself); refused", path=path)
        on_path.add(key)
        stack.append((node, True))
        for c in children:
            if id(c) in on_path:
                raise BklvaError(f"{what} holds a recursive alias (a node that contains itself); refused", path=path)
            if id(c) not in size:
                stack.append((c, False))


def _children(node) -> list:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [x for pair in node.value for x in pair]
    return []


def _short(text: str, limit: int = 160) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit] + "..."
