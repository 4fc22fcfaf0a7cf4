"""The layout's rules, read from the source: the packages import each other without a
cycle, the SITL vehicle shares no code with the controller or the missions, and on the
offboard side one package speaks MAVLink (``offboard/link/``)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("offboard", "sitl_plant", "mission")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top_level_imports(path: Path) -> set[str]:
    """What the module imports when it is imported (not inside functions)."""
    names: set[str] = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}

    def own(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        targets = {own(name) for name in _top_level_imports(path)}
        graph[module] = {t for t in targets if t is not None and t != module}
    return graph


def test_that_the_packages_import_each_other_without_a_cycle() -> None:
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []
    cycles: list[list[str]] = []

    def visit(module: str) -> None:
        state[module] = 1
        path.append(module)
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                cycles.append([*path[path.index(target) :], target])
            elif target not in state:
                visit(target)
        path.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)
    assert len(graph) > 80  # the walk saw the packages
    assert cycles == [], "\n".join(" -> ".join(c) for c in cycles)


def test_that_the_sitl_vehicle_imports_neither_the_controller_nor_the_missions() -> None:
    graph = _graph()
    crossing = [
        (module, target)
        for module, targets in graph.items()
        if module.startswith("sitl_plant")
        for target in targets
        if target.startswith(("offboard", "mission"))
    ]
    assert crossing == []


def test_that_on_the_offboard_side_only_the_link_imports_pymavlink() -> None:
    speaking = sorted(
        _module_name(path)
        for path in (REPO / "offboard").rglob("*.py")
        if any(name.split(".")[0] == "pymavlink" for name in _top_level_imports(path))
    )
    assert speaking and all(m.startswith("offboard.link.") for m in speaking), speaking
