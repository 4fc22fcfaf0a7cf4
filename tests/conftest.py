"""The suite's layers, as markers (``pyproject.toml``): ``integration`` (processes or
sockets talking MAVLink over loopback UDP), ``compat`` (independent clients: MAVSDK,
MAVProxy), and ``unit`` for everything else (pure functions and classes in process), so
that ``python -m pytest -m unit`` runs the fast layer alone."""

from __future__ import annotations

import pytest

OUTER_LAYERS = ("integration", "compat")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if not any(item.get_closest_marker(layer) for layer in OUTER_LAYERS):
            item.add_marker(pytest.mark.unit)
