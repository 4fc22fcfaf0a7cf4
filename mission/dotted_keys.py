"""A mission's YAML document edited by dotted keys (``wind.constant_m_s2[2]``), as a
campaign's dimensions set them; a list index into a key the document lacks starts from
the Mission's default list."""

from __future__ import annotations

from dataclasses import fields, is_dataclass
from typing import Any

from mission.config import Mission
from mission.schema import ConfigError


def plain_yaml(value: Any) -> Any:
    """YAML values as JSON-ready Python (tuples to lists): the hash sees one form."""
    if isinstance(value, tuple | list):
        return [plain_yaml(v) for v in value]
    if isinstance(value, dict):
        return {str(k): plain_yaml(v) for k, v in value.items()}
    return value


def set_dotted(document: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """A copy of ``document`` with ``a.b[i].c`` set to ``value``, mappings created on the
    way. A list index into a key the document lacks takes the Mission's default list."""
    parts = dotted.split(".")
    return _set_parts(document, parts, value, [])


def _set_parts(node: Any, parts: list[str], value: Any, done: list[str]) -> Any:
    name, index = _split_index(parts[0])
    out = dict(node) if isinstance(node, dict) else {}
    if index is None:
        child = out.get(name)
        out[name] = value if len(parts) == 1 else _set_parts(child, parts[1:], value, [*done, name])
        return out
    items = out.get(name)
    if items is None:
        items = _mission_default([*done, name])
    if not isinstance(items, list | tuple) or not 0 <= index < len(items):
        shown = ".".join([*done, parts[0]])
        raise ConfigError(shown, items, f"a list with an item [{index}] to set")
    new = list(items)
    new[index] = (
        value if len(parts) == 1 else _set_parts(new[index], parts[1:], value, [*done, parts[0]])
    )
    out[name] = new
    return out


def _split_index(part: str) -> tuple[str, int | None]:
    if part.endswith("]") and "[" in part:
        name, _, rest = part.partition("[")
        return name, int(rest[:-1])
    return part, None


def _mission_default(path: list[str]) -> Any:
    """The default value of a Mission field by path (``["wind", "constant_m_s2"]``)."""
    node: Any = Mission
    for name in path:
        if is_dataclass(node) and isinstance(node, type):
            match = [f for f in fields(node) if f.name == name]
            if not match:
                return None
            f = match[0]
            node = f.default_factory() if callable(f.default_factory) else f.default  # type: ignore[misc]
        elif is_dataclass(node):
            node = getattr(node, name, None)
        else:
            return None
    return plain_yaml(node) if isinstance(node, tuple) else node
