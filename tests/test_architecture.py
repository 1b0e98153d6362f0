"""The package layout: imports point one way (crane -> ocp -> solvers -> sim -> io -> the
application modules), lazy imports included, and no module imports itself through others.

The graph is read from the source (AST), so an import inside a function counts too. The checker
is tested on a small planted package, so a broken checker cannot pass the real code silently.
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "kbplan"

#: layer of each top-level module or subpackage of kbplan; a name not listed is an application
#: module (planner, cli, regress, bench, ...), the top layer, which nothing below may import
LAYERS = {"errors": 0, "formats": 0, "codegen": 0, "version": 0, "shipped": 0, "crane": 1,
          "ocp": 2, "solvers": 3,
          "sim": 4, "io": 5}
TOP = 9


def _module_name(root: Path, f: Path) -> str:
    parts = (root.name, *f.relative_to(root).with_suffix("").parts)
    return ".".join(parts).removesuffix(".__init__")


def import_graph(root: Path) -> dict[str, set[str]]:
    """module -> the package modules it imports anywhere in its source (relative imports
    resolved; ``from a import b`` counts ``a.b`` when that is a module)."""
    pkg = root.name
    modules = {_module_name(root, f): f for f in root.rglob("*.py")}
    edges: dict[str, set[str]] = {}
    for mod, f in modules.items():
        is_pkg = f.name == "__init__.py"
        deps: set[str] = set()
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(n, ast.ImportFrom):
                base = n.module or ""
                if n.level:
                    anchor = mod.split(".")[: len(mod.split(".")) - n.level + is_pkg]
                    base = ".".join([*anchor, *([base] if base else [])])
                if base != pkg and not base.startswith(pkg + "."):
                    continue
                deps.add(base)
                deps |= {f"{base}.{a.name}" for a in n.names if f"{base}.{a.name}" in modules}
            elif isinstance(n, ast.Import):
                deps |= {a.name for a in n.names if a.name.split(".")[0] == pkg}
        edges[mod] = {d for d in deps if d in modules and d != mod}
    return edges


def layer(mod: str) -> int:
    parts = mod.split(".")
    return TOP if len(parts) == 1 else LAYERS.get(parts[1], TOP)


def layer_violations(edges: dict[str, set[str]]) -> list[str]:
    return sorted(f"{a} (layer {layer(a)}) imports {b} (layer {layer(b)})"
                  for a, ds in edges.items() for b in ds if layer(b) > layer(a))


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle found by depth-first search from each module (one per start)."""
    found = []
    for start in sorted(edges):
        stack = [(start, [start])]
        seen: set[str] = set()
        while stack:
            node, path = stack.pop()
            for d in sorted(edges.get(node, ())):
                if d == start:
                    found.append([*path, d])
                elif d not in seen and d not in path:
                    seen.add(d)
                    stack.append((d, [*path, d]))
    return found


def test_no_module_imports_a_higher_layer() -> None:
    assert layer_violations(import_graph(ROOT)) == []


def test_no_import_cycle() -> None:
    assert cycles(import_graph(ROOT)) == []


def test_the_graph_is_read_from_the_real_modules() -> None:
    """The graph holds the edges we know exist (so an empty graph cannot pass the checks)."""
    edges = import_graph(ROOT)
    assert "kbplan.crane.model" in edges["kbplan.ocp.poses"]  # a lazy import
    assert "kbplan.ocp.problem" in edges["kbplan.solvers.ddp"]
    assert {"kbplan.crane", "kbplan.ocp", "kbplan.solvers", "kbplan.io"} <= {
        ".".join(m.split(".")[:2]) for m in edges}


def _plant(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "kbplan"
    for name, text in files.items():
        f = root / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(inspect.cleandoc(text) + "\n")
    return root


def test_checker_finds_a_lazy_upward_import(tmp_path: Path) -> None:
    root = _plant(tmp_path, {
        "__init__.py": "", "crane/__init__.py": "", "io/__init__.py": "",
        "crane/model.py": """
            def f():
                from kbplan.io import result
                return result
        """,
        "io/result.py": "from ..crane import model\n",
    })
    edges = import_graph(root)
    assert edges["kbplan.io.result"] == {"kbplan.crane", "kbplan.crane.model"}
    assert layer_violations(edges) == [
        "kbplan.crane.model (layer 1) imports kbplan.io (layer 5)",
        "kbplan.crane.model (layer 1) imports kbplan.io.result (layer 5)"]


@pytest.mark.parametrize("style", ["absolute", "relative"])
def test_checker_finds_a_cycle_within_a_layer(tmp_path: Path, style: str) -> None:
    imp = {"absolute": "from kbplan.ocp import {}", "relative": "from . import {}"}[style]
    root = _plant(tmp_path, {
        "__init__.py": "", "ocp/__init__.py": "",
        "ocp/a.py": imp.format("b"), "ocp/b.py": imp.format("c"), "ocp/c.py": imp.format("a"),
    })
    edges = import_graph(root)
    assert layer_violations(edges) == []
    assert ["kbplan.ocp.a", "kbplan.ocp.b", "kbplan.ocp.c", "kbplan.ocp.a"] in cycles(edges)


def test_every_backend_is_a_module_with_the_same_solve() -> None:
    """The registry's contract: each backend module has ``solve(problem, variant, progress)``
    returning a Run (checked on the annotations, so a backend returning its own result type
    is caught)."""
    import importlib

    from kbplan.solvers import BACKENDS

    for name, (module, variants) in BACKENDS.items():
        solve = importlib.import_module(module).solve
        sig = inspect.signature(solve)
        assert list(sig.parameters) == ["problem", "variant", "progress"], name
        assert sig.return_annotation in ("Run", "kbplan.ocp.evaluate.Run"), name
        assert variants, name


#: the most lines a function may have, its docstring not counted (issue 21: longer ones are
#: split into named helpers, so each step can be read and changed on its own)
MAX_FUNCTION_LINES = 60


def long_functions(root: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """'path:line name (n lines)' of every function longer than ``limit`` lines without its
    docstring (a nested function counts within its parent and on its own)."""
    out = []
    for f in sorted(root.rglob("*.py")):
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            if not isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            lines = n.end_lineno - n.lineno + 1
            if ast.get_docstring(n) is not None:
                lines -= n.body[0].end_lineno - n.body[0].lineno + 1
            if lines > limit:
                out.append(f"{f.relative_to(root.parent)}:{n.lineno} {n.name} ({lines} lines)")
    return out


def test_no_function_is_longer_than_the_limit() -> None:
    assert long_functions(ROOT) == []


def test_length_checker_counts_code_not_docstrings(tmp_path: Path) -> None:
    def source(name: str, code_lines: int, doc_lines: int = 0) -> str:
        doc = ['    """' + "\n".join(["d"] * doc_lines) + '"""'] if doc_lines else []
        return "\n".join([f"def {name}():", *doc, *["    x = 1"] * (code_lines - 1)])

    root = _plant(tmp_path, {"m.py": "\n\n".join([
        source("at_limit", 60), source("over", 61), source("long_docstring", 50, 30)])})
    assert long_functions(root) == ["kbplan/m.py:62 over (61 lines)"]


#: (start, stop) of the state's parts written as numbers: q, qd, the sway angles and rates
STATE_SLICES = {(None, 10), (0, 10), (10, None), (10, 20), (None, 20), (8, 10), (18, 20)}


def literal_state_slices(root: Path) -> list[str]:
    """'path:line' of every slice of the state by number (``x[:10]``, ``X[:, 8:10]``) outside
    kbplan/crane/, which names them (``sym.Q_PART``, ``sym.SWAY_ANGLES``, ...); a hash's
    prefix (``hexdigest()[:20]``) is no state."""
    out = []
    for f in sorted(root.rglob("*.py")):
        if f.relative_to(root).parts[0] == "crane":
            continue
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            if not isinstance(n, ast.Subscript) or _is_digest(n.value):
                continue
            parts = n.slice.elts if isinstance(n.slice, ast.Tuple) else [n.slice]
            for s in parts:
                if isinstance(s, ast.Slice) and s.step is None and (
                        _const(s.lower), _const(s.upper)) in STATE_SLICES:
                    out.append(f"{f.relative_to(root.parent)}:{n.lineno}")
    return out


def _is_digest(node: ast.expr) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == "hexdigest")


def _const(node: ast.expr | None) -> object:
    return node.value if isinstance(node, ast.Constant) else None if node is None else "?"


def test_state_parts_are_named_outside_crane() -> None:
    assert literal_state_slices(ROOT) == []


def test_slice_checker_finds_numbered_state_parts(tmp_path: Path) -> None:
    root = _plant(tmp_path, {
        "io/a.py": "q = x[:10]\nsway = np.abs(f(x))[:, 8:10]\nkey = h.hexdigest()[:20]\n"
                    "first = x[:3]\n",
        "crane/b.py": "q = x[:10]\n",
    })
    assert literal_state_slices(root) == ["kbplan/io/a.py:1", "kbplan/io/a.py:2"]
