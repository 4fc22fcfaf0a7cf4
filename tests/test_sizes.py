"""The packages' sizes, read from the source: a module a reader can hold in mind (about
600 lines at the most) and functions that fit on a screen (about 60 lines, docstring
included). Where one stays longer, ``ALLOWED_*`` names it and says why."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("offboard", "sitl_plant", "mission")
MAX_MODULE_LINES = 620
MAX_FUNCTION_LINES = 60

# module path -> why it stays longer
ALLOWED_MODULES: dict[str, str] = {}
# "path:qualified name" -> why it stays longer
ALLOWED_FUNCTIONS: dict[str, str] = {}


def _sources() -> dict[str, str]:
    return {
        path.relative_to(REPO).as_posix(): path.read_text(encoding="utf-8")
        for pkg in PACKAGES
        for path in sorted((REPO / pkg).rglob("*.py"))
    }


def _functions(tree: ast.Module) -> list[tuple[str, int]]:
    """(qualified name, lines from ``def`` to the last line) of every function, nested
    ones and methods included."""
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = prefix + child.name
                assert child.end_lineno is not None
                found.append((name, child.end_lineno - child.lineno + 1))
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(tree, "")
    return found


def test_that_no_package_module_is_longer_than_about_600_lines() -> None:
    sources = _sources()
    assert len(sources) > 80  # the walk saw the packages
    long = {
        path: len(text.splitlines())
        for path, text in sources.items()
        if len(text.splitlines()) > MAX_MODULE_LINES and path not in ALLOWED_MODULES
    }
    assert long == {}


def test_that_no_package_function_is_longer_than_about_60_lines() -> None:
    long = {
        f"{path}:{name}": lines
        for path, text in _sources().items()
        for name, lines in _functions(ast.parse(text))
        if lines > MAX_FUNCTION_LINES and f"{path}:{name}" not in ALLOWED_FUNCTIONS
    }
    assert long == {}


def test_that_the_allow_lists_name_only_what_is_still_long() -> None:
    sources = _sources()
    lengths = {
        f"{path}:{name}": lines
        for path, text in sources.items()
        for name, lines in _functions(ast.parse(text))
    }
    stale_modules = [
        path
        for path in ALLOWED_MODULES
        if path not in sources or len(sources[path].splitlines()) <= MAX_MODULE_LINES
    ]
    stale_functions = [
        key for key in ALLOWED_FUNCTIONS if lengths.get(key, 0) <= MAX_FUNCTION_LINES
    ]
    assert stale_modules == [] and stale_functions == []


def test_that_the_function_walk_measures_methods_and_nested_functions() -> None:
    tree = ast.parse(
        "class A:\n    def f(self):\n        def g():\n            pass\n        return g\n"
    )
    assert _functions(tree) == [("A.f", 4), ("A.f.g", 2)]
