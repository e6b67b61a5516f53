"""The package's shape: the layer contract, no import cycles, documented lazy imports only.

docs/architecture.md draws the layers; ``[tool.importlinter]`` in pyproject.toml holds them
and ``make lint`` runs ``lint-imports``. These tests check that the contract is kept, that it
really fails when broken, that the module import graph has no cycle, and that every
function-level import of a package module is one of the documented kinds.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "trailblazer"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
#: Third-party packages whose import is slow or large: a module that loads one of them at
#: import time may be imported lazily (inside a function) by the modules that need it.
HEAVY = frozenset({"torch", "transformers", "matplotlib", "numba"})


def _lint_imports(cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_layer_contract_kept() -> None:
    res = _lint_imports(ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout


def _contract_copy(tmp_path: Path) -> Path:
    """A copy of the package and its import-linter configuration under ``tmp_path``."""
    shutil.copytree(SRC, tmp_path / "trailblazer", ignore=shutil.ignore_patterns("data"))
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    il = cfg["tool"]["importlinter"]
    lines = ["[importlinter]", f"root_package = {il['root_package']}", ""]
    for c in il["contracts"]:
        lines.append(f"[importlinter:contract:{c['id']}]")
        for key, value in c.items():
            if key == "id":
                continue
            if isinstance(value, list):
                lines.append(f"{key} =")
                lines.extend(f"    {v}" for v in value)
            else:
                lines.append(f"{key} = {value}")
        lines.append("")
    (tmp_path / ".importlinter").write_text("\n".join(lines), encoding="utf-8")
    return tmp_path


@pytest.mark.parametrize(
    ("module", "line"),
    [
        ("grid.py", "import trailblazer.cli.app"),  # core importing the top layer
        ("io/osm.py", "from trailblazer.features import terrain"),  # io above features
        ("sim/roads.py", "import trailblazer.segmentation.superclasses"),  # independent
        ("segmentation/files.py", "from trailblazer.segmentation.train import train"),  # cycle
    ],
)
def test_forbidden_import_breaks_the_contract(tmp_path: Path, module: str, line: str) -> None:
    root = _contract_copy(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(root)}
    assert _lint_imports(root, env).returncode == 0, "the copy must pass before the change"
    target = root / "trailblazer" / module
    target.write_text(target.read_text(encoding="utf-8") + f"\n{line}  # forbidden\n")
    res = _lint_imports(root, env)
    assert res.returncode != 0
    assert "BROKEN" in res.stdout


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in sorted(graph.modules):
        if root in index:
            continue
        work: list[tuple[str, Iterator[str]]] = []
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        work.append((root, iter(sorted(graph.find_modules_directly_imported_by(root)))))
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph.find_modules_directly_imported_by(nxt)))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_no_import_cycle() -> None:
    """Module-level import graph (lazy imports included) has no cycle at all."""
    graph = grimp.build_graph("trailblazer", cache_dir=None)
    cycles = _cycles(graph)
    assert cycles == [], cycles


def test_cycle_finder_finds_a_cycle() -> None:
    graph = grimp.ImportGraph()
    for a, b in [("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")]:
        graph.add_import(importer=a, imported=b)
    assert _cycles(graph) == [["p.a", "p.b", "p.c"]]


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> tuple[set[str], list[tuple[int, list[str]]]]:
    """Top-level imported names and function-level imports ``(line, names)`` of a module.

    ``if TYPE_CHECKING:`` blocks are left out: they never run.
    """
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    top: set[str] = set()
    lazy: list[tuple[int, list[str]]] = []

    def names(node: ast.Import | ast.ImportFrom) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        if node.level:
            up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
            base = ".".join([*up, *([node.module] if node.module else [])])
        return [base, *(f"{base}.{a.name}" for a in node.names)]

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            func = in_func or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import | ast.ImportFrom):
                if func:
                    lazy.append((child.lineno, names(child)))
                else:
                    top.update(names(child))
            visit(child, func)

    visit(ast.parse(path.read_text(encoding="utf-8")), False)
    return top, lazy


def _heavy_modules(top: dict[str, set[str]]) -> set[str]:
    """Package modules that load a :data:`HEAVY` package when imported."""
    heavy: set[str] = set()
    changed = True
    while changed:
        changed = False
        for mod, deps in top.items():
            if mod in heavy:
                continue
            parents = {mod.rsplit(".", i)[0] for i in range(1, mod.count(".") + 1)}
            for d in deps | parents:
                if d.split(".")[0] in HEAVY or (d in heavy and d != mod):
                    heavy.add(mod)
                    changed = True
                    break
    return heavy


def test_lazy_imports_are_the_documented_ones() -> None:
    """A function-level import of a package module is allowed in two places only.

    1. In ``cli/`` command bodies: each command loads only what it runs, so ``--help``
       and ``plan`` stay quick and free of torch.
    2. Anywhere, of a module that loads torch, transformers, matplotlib or numba at import
       (docs/architecture.md, "Lazy imports").
    """
    modules = {_module_name(p): p for p in SRC.rglob("*.py")}
    scanned = {m: _imports(p) for m, p in modules.items()}
    heavy = _heavy_modules({m: top for m, (top, _) in scanned.items()})
    assert {"trailblazer.models.costmap_net", "trailblazer.planning.search"} <= heavy
    assert "trailblazer.io.geotiff" not in heavy
    undocumented = []
    for mod, (_, lazy) in sorted(scanned.items()):
        if mod.startswith("trailblazer.cli."):
            continue
        for line, names in lazy:
            targets = [n for n in names if n in modules]
            if targets and not any(t in heavy for t in targets):
                undocumented.append(f"{modules[mod].relative_to(ROOT)}:{line} {targets}")
    assert undocumented == [], "lazy imports of light modules: " + "; ".join(undocumented)
