"""Typed YAML loading: mapping documents onto frozen dataclasses, with errors that name
the key path, the offending value and what was expected.

Every configuration file of flmpc (airframes, missions, controller parameters) goes
through :func:`build`, so a bad file always fails the same way, before anything starts.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from offboard.validation import InvalidValue, require

__all__ = ["ConfigError", "InvalidValue", "build", "read_yaml", "require"]

T = TypeVar("T")


class ConfigError(InvalidValue):
    """A configuration value is wrong. ``str(err)`` is the one line shown to the user."""

    def __init__(self, key: str, value: Any, expected: str, source: str = "") -> None:
        super().__init__(key, value, expected)
        self.source = source
        where = f"{source}: " if source else ""
        shown = repr(value)
        if len(shown) > 60:
            shown = shown[:57] + "..."
        self.args = (f"{where}{key or '<document>'}: got {shown}, expected {expected}",)


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; unreadable, non-YAML or non-mapping files raise ConfigError."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("", source, f"a readable UTF-8 file ({exc.__class__.__name__})") from exc
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError("", "<unparsable>", f"valid YAML{line}", source) from exc
    if not isinstance(document, dict):
        raise ConfigError("", document, "a mapping of keys to values", source)
    return document


def bundled_names(folder: Path) -> list[str]:
    """Names of the YAML files bundled in ``folder`` (sorted)."""
    return sorted(p.stem for p in folder.glob("*.yaml"))


def resolve_bundled(name_or_path: str | Path, folder: Path, what: str) -> Path:
    """File of a bundled name in ``folder``, or the given path. A ``Path``, or a string
    with a directory separator or a ``.yaml``/``.yml`` suffix, is a path; anything else a
    name, which must exist (ConfigError keyed ``what`` otherwise)."""
    if isinstance(name_or_path, Path):
        return name_or_path
    text = str(name_or_path)
    if "/" in text or "\\" in text or text.endswith((".yaml", ".yml")):
        return Path(text)
    path = folder / f"{text}.yaml"
    if not path.is_file():
        known = ", ".join(bundled_names(folder))
        raise ConfigError(what, text, f"a bundled {what} ({known}) or a path to a YAML file")
    return path


def build(cls: type[T], data: Any, key: str = "", source: str = "") -> T:
    """Build dataclass ``cls`` from a parsed YAML mapping, validating every field.

    Fields without a default are required; unknown keys are errors (a typo must not be
    silently ignored). A dataclass may define ``_validate(self) -> None`` that raises
    ConfigError for cross-field rules; it is called after construction.
    """
    value = _convert(cls, data, key, source)
    return typing.cast(T, value)


def _convert(tp: Any, data: Any, key: str, source: str) -> Any:
    if tp is Any:  # a value checked by its user (a campaign's dimension values)
        return data
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _convert_dataclass(tp, data, key, source)
    if origin in (typing.Union, types.UnionType):
        return _convert_union(typing.get_args(tp), data, key, source)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return tp(_one_of([member.value for member in tp], data, key, source))
    if origin is typing.Literal:
        return _one_of(typing.get_args(tp), data, key, source)
    if origin is tuple:
        return _convert_tuple(typing.get_args(tp), data, key, source)
    if origin is dict:
        return _convert_dict(typing.get_args(tp), data, key, source)
    if tp in _SCALARS:
        return _convert_scalar(tp, data, key, source)
    raise TypeError(f"unsupported field type {tp!r} at {key}")


def _convert_union(options: tuple[Any, ...], data: Any, key: str, source: str) -> Any:
    if data is None and type(None) in options:
        return None
    by_kind = _kinds(options)
    if by_kind:
        # A tagged union: the 'kind' key picks the member, so errors name its keys.
        kind = data.get("kind", "<missing>") if isinstance(data, dict) else data
        if not isinstance(kind, str) or kind not in by_kind:
            allowed = ", ".join(repr(k) for k in by_kind)
            raise ConfigError(_join(key, "kind"), kind, f"one of {allowed}", source)
        return _convert(by_kind[kind], data, key, source)
    errors = []
    for option in options:
        if option is type(None):
            continue
        try:
            return _convert(option, data, key, source)
        except ConfigError as exc:
            errors.append(exc.expected)
    raise ConfigError(key, data, " or ".join(errors), source)


def _one_of(choices: Sequence[Any], data: Any, key: str, source: str) -> Any:
    if data not in choices:
        raise ConfigError(key, data, "one of " + ", ".join(repr(c) for c in choices), source)
    return data


def _convert_tuple(args: tuple[Any, ...], data: Any, key: str, source: str) -> tuple[Any, ...]:
    if not isinstance(data, list | tuple):
        raise ConfigError(key, data, "a list", source)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(args[0], item, f"{key}[{i}]", source) for i, item in enumerate(data))
    if len(data) != len(args):
        raise ConfigError(key, data, f"a list of {len(args)} values", source)
    return tuple(
        _convert(arg, item, f"{key}[{i}]", source)
        for i, (arg, item) in enumerate(zip(args, data, strict=True))
    )


def _convert_dict(args: tuple[Any, ...], data: Any, key: str, source: str) -> dict[Any, Any]:
    key_type, value_type = args
    if not isinstance(data, dict):
        raise ConfigError(key, data, "a mapping", source)
    return {
        _convert(key_type, name, key, source): _convert(
            value_type, value, _join(key, str(name)), source
        )
        for name, value in data.items()
    }


# each scalar type: whether a YAML value is one, and what the message says was expected
# (a bool is not a number here, though Python's bool is an int)
_SCALARS: dict[type, tuple[Callable[[Any], bool], str]] = {
    float: (lambda v: not isinstance(v, bool) and isinstance(v, int | float), "a number"),
    int: (lambda v: not isinstance(v, bool) and isinstance(v, int), "an integer"),
    bool: (lambda v: isinstance(v, bool), "true or false"),
    str: (lambda v: isinstance(v, str), "a string"),
}


def _convert_scalar(tp: type, data: Any, key: str, source: str) -> Any:
    accepts, expected = _SCALARS[tp]
    if not accepts(data):
        raise ConfigError(key, data, expected, source)
    if tp is float:
        if not math.isfinite(data):
            raise ConfigError(key, data, "a finite number", source)
        return float(data)
    return data


def _convert_dataclass(cls: type, data: Any, key: str, source: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(key, data, f"a mapping ({cls.__name__})", source)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for name in data:
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(
                _join(key, str(name)), data[name], f"no such key (known: {known})", source
            )
    kwargs = {}
    for name, field in fields.items():
        path = _join(key, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], path, source)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(path, "<missing>", "a value (required key)", source)
    instance = cls(**kwargs)
    validate = getattr(instance, "_validate", None)
    if validate is not None:
        try:
            validate()
        except InvalidValue as exc:
            raise ConfigError(_join(key, exc.key), exc.value, exc.expected, source) from None
    return instance


def _kinds(options: tuple[Any, ...]) -> dict[str, type]:
    """``{kind: member}`` when every member is a dataclass with a Literal ``kind`` field."""
    found: dict[str, type] = {}
    for option in options:
        if option is type(None):
            continue
        if not (dataclasses.is_dataclass(option) and isinstance(option, type)):
            return {}
        hint = typing.get_type_hints(option).get("kind")
        if typing.get_origin(hint) is not typing.Literal:
            return {}
        for value in typing.get_args(hint):
            found[value] = option
    return found


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name
