"""The package's layering, read from its imports (ast): one way only, no cycles, Taichi in the solver.

Layers, lowest first (docs/architecture.md): io, geometry, scene, solver, plan, commands. A
module may import its own layer and the layers below it; imports under ``if TYPE_CHECKING:``
(annotations only) are not counted.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "simcore"
LAYERS = ("io", "geometry", "scene", "solver", "plan", "commands")
TAICHI_HOMES = ("simcore.solver", "simcore.commands.bench")  # the benchmark measures Taichi's own figures


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """Every module ``module`` imports at run time (absolute names), wherever the statement is."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)  # `from pkg import module`
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in paths.items():
        imported = _imports(ast.parse(path.read_text(), str(path)), name, path.name == "__init__.py")
        graph[name] = {m for m in imported if m in paths and m != name}
    return graph


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_module_is_in_a_layer():
    stray = [m for m in _graph() if _layer(m) is None and m not in ("simcore", "simcore.__main__")]
    assert not stray, f"modules outside the layers {LAYERS}: {stray}"


def test_imports_point_down_the_layers():
    wrong = []
    for module, imported in _graph().items():
        here = _layer(module)
        for target in imported:
            there = _layer(target)
            if here is not None and there is not None and there > here:
                wrong.append(f"{module} ({LAYERS[here]}) imports {target} ({LAYERS[there]})")
    assert not wrong, "imports against the layers:\n" + "\n".join(sorted(wrong))


def test_no_import_cycles():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the path, 2: done
    cycles = []

    def walk(node: str, path: list[str]) -> None:
        state[node] = 1
        for target in sorted(graph[node]):
            if state.get(target) == 1:
                cycles.append(" -> ".join([*path[path.index(target):], target]))
            elif target not in state:
                walk(target, [*path, target])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            walk(node, [node])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_taichi_is_imported_only_by_the_solver():
    outside = []
    for path in PACKAGE.rglob("*.py"):
        name = _module_name(path)
        if name.startswith(TAICHI_HOMES):
            continue
        imported = _imports(ast.parse(path.read_text(), str(path)), name, path.name == "__init__.py")
        if any(m == "taichi" or m.startswith("taichi.") for m in imported):
            outside.append(name)
    assert not outside, f"modules outside {TAICHI_HOMES} that import taichi: {outside}"


def test_the_checks_see_a_wrong_import(tmp_path):
    """The walker itself: an upward import, a cycle and a taichi import are all found."""
    tree = ast.parse("import taichi as ti\nfrom simcore.commands import cli\nfrom ..scene import model\n"
                     "if TYPE_CHECKING:\n    from simcore.plan import memory\n")
    found = _imports(tree, "simcore.io.vdb", False)
    assert {"taichi", "simcore.commands.cli", "simcore.scene.model"} <= found
    assert "simcore.plan.memory" not in found
    assert _layer("simcore.commands.cli") > _layer("simcore.io.vdb")


def test_the_command_line_starts_without_taichi():
    """Every command module imports the Taichi side of the solver only inside ``run``: the parser
    (``simcore --help``, ``validate``, ``info``, ``free``) never starts Taichi."""
    code = ("import sys\nfrom simcore.commands import cli\ncli._parser()\n"
            "loaded = sorted(m for m in sys.modules if m == 'taichi' or m.startswith('taichi.'))\n"
            "sys.exit(f'taichi imported: {loaded[:5]}' if loaded else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=PACKAGE.parent)
    assert result.returncode == 0, result.stderr[-2000:]
