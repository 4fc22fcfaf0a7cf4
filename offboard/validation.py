"""Parameter checks that name the key, the value and what was expected."""

from __future__ import annotations

from typing import Any


class InvalidValue(ValueError):
    """A parameter is out of its domain; ``key`` is relative to the object checked."""

    def __init__(self, key: str, value: Any, expected: str) -> None:
        super().__init__(f"{key}: got {value!r}, expected {expected}")
        self.key = key
        self.value = value
        self.expected = expected


def require(condition: bool, key: str, value: Any, expected: str) -> None:
    """Raise InvalidValue(key, value, expected) unless ``condition``; for ``_validate``."""
    if not condition:
        raise InvalidValue(key, value, expected)
