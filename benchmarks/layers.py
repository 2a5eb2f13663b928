"""How bklva's imports read against its layer order: what tests/test_layers.py asserts, counted.

    python benchmarks/layers.py

The layer order is the import-linter contract in pyproject.toml ([tool.importlinter], id
"layers"): the top imports the bottom only, and siblings written ``a | b`` do not import each
other. The script prints, for the tree it lies in (``src/``, whatever is installed):

  (a) import-linter's verdict on the contracts (``lint-imports``), with the broken chains;
  (b) upward imports: direct imports from a lower layer to a higher one, or between
      independent siblings, counted by package pair, each import with its file and line;
  (c) import cycles: the strongly connected components of grimp's module graph, with the
      imports that close them (a function-local import closes a cycle as much as any other);
  (d) function-local imports of anything but the optional heavy extras (ray, bosdyn, torch,
      transformers), counted and listed as file:line;
  (e) functions over 80 lines in src/bklva/agent, src/bklva/belief and src/bklva/cli.py.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import tomllib
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import grimp
import networkx as nx

REPO = Path(__file__).resolve().parent.parent
SRC = REPO / "src"
PACKAGE = "bklva"
PYPROJECT = REPO / "pyproject.toml"
CONTRACT = "layers"
# Optional heavy extras (ray, spot, molmo/sam, local): imported where used. And four core dependencies
# loaded on first use because they are heavy and most commands never need them: matplotlib (pyplot
# costs about 1.1 s of every start of the command line), openai (about 1 s: only where a model client
# is made), scipy.optimize (about 0.6 s: only at the first assignment of detections to objects) and
# pybullet (the renderer, not needed with --no-render or for contingent PDDL). And dd (the BDDs of the
# initial worlds: only where a contingent problem's belief is built).
EXTRAS = ("ray", "bosdyn", "torch", "transformers", "llama_cpp", "yaml", "matplotlib", "pybullet", "openai", "scipy",
          "dd")
LONG = 80
LONG_WHERE = ("src/bklva/agent", "src/bklva/belief", "src/bklva/cli.py")


@dataclass(frozen=True)
class Found:
    """One finding at a place in the source: ``file:line  what``."""

    file: str
    line: int
    what: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}  {self.what}"


def _contracts() -> list[dict]:
    return tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]["contracts"]


def layer_order() -> list[tuple[list[str], bool]]:
    """The contract's layers, top first: (package names, whether they are independent siblings)."""
    (contract,) = [c for c in _contracts() if c.get("id") == CONTRACT]
    order = []
    for layer in contract["layers"]:
        sep = "|" if "|" in layer else ":"
        names = [n.strip().strip("()") for n in layer.split(sep)]
        order.append((names, sep == "|"))
    return order


def lint_imports() -> tuple[bool, str]:
    """Run import-linter on pyproject.toml's contracts: (kept, its report)."""
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe) if exe.exists() else shutil.which("lint-imports") or "lint-imports",
           str(PYPROJECT), "--no-cache", "--no-logo"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    return proc.returncode == 0, (proc.stdout + proc.stderr).strip()


def import_graph() -> grimp.ImportGraph:
    """grimp's graph of every import between bklva's modules, those inside functions included."""
    if str(SRC) not in sys.path:
        sys.path.insert(0, str(SRC))
    return grimp.build_graph(PACKAGE, cache_dir=None)


def _file(module: str) -> str:
    """The source file of a module, relative to the repository."""
    path = SRC.joinpath(*module.split("."))
    return str((path / "__init__.py" if path.is_dir() else path.with_suffix(".py")).relative_to(REPO))


def _imports(graph: grimp.ImportGraph):
    """Every direct import in the graph: (importer, imported, line)."""
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            details = graph.get_import_details(importer=importer, imported=imported)
            for line in sorted({d["line_number"] for d in details}) or [0]:
                yield importer, imported, line


def _under(module: str, packages: list[str]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def upward_imports(graph: grimp.ImportGraph) -> dict[tuple[str, str], list[Found]]:
    """Direct imports against the layer order or a forbidden contract, by (importing, imported) package."""
    forbidden = [(c["source_modules"], c["forbidden_modules"]) for c in _contracts() if c["type"] == "forbidden"]
    rank, independent = {}, {}
    for i, (names, is_independent) in enumerate(layer_order()):
        for name in names:
            rank[name], independent[name] = i, is_independent
    found: dict[tuple[str, str], list[Found]] = defaultdict(list)
    for importer, imported, line in _imports(graph):
        a, b = (m.split(".")[1] if "." in m else None for m in (importer, imported))
        if a is None or b is None or a == b or a not in rank or b not in rank:
            continue
        if (rank[a] > rank[b] or (rank[a] == rank[b] and independent[a])
                or any(_under(importer, s) and _under(imported, f) for s, f in forbidden)):
            found[(a, b)].append(Found(_file(importer), line, f"{importer} -> {imported}"))
    return dict(sorted(found.items()))


def import_cycles(graph: grimp.ImportGraph) -> list[tuple[list[str], list[Found]]]:
    """Each cycle among modules (a strongly connected component): its modules and the imports in it."""
    local = {(f.file, f.line) for f in local_imports(everything=True)}
    g = nx.DiGraph()
    lines = defaultdict(list)
    for importer, imported, line in _imports(graph):
        g.add_edge(importer, imported)
        lines[(importer, imported)].append(line)
    cycles = []
    for component in nx.strongly_connected_components(g):
        if len(component) < 2 and not any(g.has_edge(m, m) for m in component):
            continue
        inside = []
        for a, b in sorted(g.subgraph(component).edges):
            for line in lines[(a, b)]:
                where = " (in a function)" if (_file(a), line) in local else ""
                inside.append(Found(_file(a), line, f"{a} -> {b}{where}"))
        cycles.append((sorted(component), inside))
    return sorted(cycles, key=lambda c: (-len(c[0]), c[0]))


def _sources(where: tuple[str, ...] = ("src/bklva",)):
    for w in where:
        path = REPO / w
        for f in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            yield str(f.relative_to(REPO)), ast.parse(f.read_text(), filename=str(f))


def _in_functions(tree: ast.AST):
    """(node, the function it is in or None, the scope's dotted prefix) for every node in ``tree``."""
    stack = [(tree, None, "")]
    while stack:
        node, function, prefix = stack.pop()
        for child in ast.iter_child_nodes(node):
            yield child, function, prefix
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                inner = function if isinstance(child, ast.ClassDef) else name
                stack.append((child, inner, name + "."))
            else:
                stack.append((child, function, prefix))


def local_imports(everything: bool = False) -> list[Found]:
    """Import statements inside functions, of anything but the optional heavy extras."""
    found = []
    for file, tree in _sources():
        for node, function, _ in _in_functions(tree):
            if function is None or not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or "."]
            if not everything and all(n.split(".")[0] in EXTRAS for n in names):
                continue
            found.append(Found(file, node.lineno, f"{ast.unparse(node)}  (in {function})"))
    return sorted(found, key=lambda f: (f.file, f.line))


def long_functions(limit: int = LONG) -> list[Found]:
    """Functions and methods longer than ``limit`` lines (the def line to the last)."""
    found = []
    for file, tree in _sources(LONG_WHERE):
        for node, _, prefix in _in_functions(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                size = node.end_lineno - node.lineno + 1
                if size > limit:
                    found.append(Found(file, node.lineno, f"{prefix}{node.name}: {size} lines"))
    return sorted(found, key=lambda f: (f.file, f.line))


def main() -> int:
    kept, report = lint_imports()
    print("(a) import-linter:", "kept" if kept else "BROKEN")
    print("\n".join("    " + line if line else "" for line in report.splitlines()))
    graph = import_graph()
    print(f"\n{len(graph.modules)} modules, {graph.count_imports()} imports between them")

    upward = upward_imports(graph)
    print(f"\n(b) upward imports (and forbidden ones): {sum(map(len, upward.values()))} in {len(upward)} package pairs")
    for (a, b), imports in upward.items():
        print(f"  {a} -> {b}: {len(imports)}")
        for f in imports:
            print(f"      {f}")

    cycles = import_cycles(graph)
    print(f"\n(c) import cycles: {len(cycles)}")
    for modules, inside in cycles:
        print(f"  {len(modules)} modules: {', '.join(modules)}")
        for f in inside:
            print(f"      {f}")

    local = local_imports()
    per_package = Counter(f.file.split("/")[2].removesuffix(".py") for f in local)
    print(f"\n(d) function-local imports (not {', '.join(EXTRAS)}): {len(local)}")
    if per_package:
        print("  by package: " + ", ".join(f"{p} {n}" for p, n in sorted(per_package.items())))
    for f in local:
        print(f"      {f}")

    long = long_functions()
    print(f"\n(e) functions over {LONG} lines in {', '.join(LONG_WHERE)}: {len(long)}")
    for f in long:
        print(f"      {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
