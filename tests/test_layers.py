"""The package's layers, read from its imports (every import, lazy ones in functions too):
no import runs back up a layer, and no two modules import each other, directly or round a
longer circle."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import sslnbv

PACKAGE = Path(sslnbv.__file__).parent
LAYERS = {
    # helpers every layer may use: specs, then their command-line parameters, files,
    # progress bars, the optional Ray engine
    "spec": 0, "spec_cli": 1, "files": 1, "progress": 1, "ray_support": 1,
    "geometry": 2, "world": 3, "env": 4, "planners": 5, "learning": 6, "evaluation": 7,
    # side by side above the evaluation, never importing one another; the speed table
    # above them (it times the ROS transport)
    "studies": 8, "ros": 8, "bench": 9,
    "cli": 10, "__main__": 11,
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, modules: set[str]) -> set[str]:
    """The package's modules that ``path`` imports (``from a import b`` counts ``a.b``
    where that is a module, else ``a``)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & modules
            found |= subs or ({node.module} & modules)
    return found


@functools.cache  # both checks read the same package: parse it once
def import_graph() -> dict[str, set[str]]:
    paths = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    return {m: imported_modules(p, set(paths)) - {m} for m, p in paths.items()}


def layer_of(module: str) -> tuple[str, int]:
    parts = module.split(".")
    if len(parts) == 1:  # sslnbv itself: its __init__ imports nothing of the package
        return "sslnbv", -1
    top = parts[1]
    if top not in LAYERS:
        raise AssertionError(f"{module}: no layer in LAYERS for {top!r}; give it one")
    return top, LAYERS[top]


def test_no_import_runs_back_up() -> None:
    upward = []
    for module, imports in import_graph().items():
        top, rank = layer_of(module)
        for other in imports:
            other_top, other_rank = layer_of(other)
            if other_top != top and other_rank >= rank:
                upward.append(f"{module} -> {other}")
    assert not upward, "imports against the layers:\n" + "\n".join(sorted(upward))


def test_no_circle_between_modules() -> None:
    graph = import_graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    circles = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for other in sorted(graph[module]):
            if state.get(other) == 1:
                circles.append(" -> ".join(path[path.index(other):] + [module, other])
                               if other in path else f"{module} -> {other}")
            elif other not in state:
                visit(other, [*path, module])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
    assert not circles, "circular imports:\n" + "\n".join(circles)


def test_the_check_sees_a_circle(tmp_path: Path) -> None:
    """The graph reader finds an import inside a function (the kind the circles hid in)."""
    source = tmp_path / "mod.py"
    source.write_text("def f():\n    from sslnbv.evaluation.harness import Done\n")
    assert imported_modules(source, {"sslnbv.evaluation.harness"}) == {
        "sslnbv.evaluation.harness"}
