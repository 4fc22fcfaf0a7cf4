"""``controller.nmpc.jit``: a CasADi function compiled to C once per source, its values
the interpreted function's, and a missing compiler one line."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

import casadi as ca

from offboard.nmpc_compile import compiled
from offboard.validation import InvalidValue

# building needs a C compiler: a machine without one gets the one-line error (tested below)
needs_compiler = pytest.mark.skipif(
    shutil.which(os.environ.get("CC", "cc")) is None, reason="no C compiler ($CC or cc)"
)


def _function(name: str = "f"):  # type: ignore[no-untyped-def]
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    return ca.Function(name, [x, p], [ca.sin(x) * p[0] + p[1], ca.jacobian(ca.dot(x, x) * p[0], x)])


@needs_compiler
def test_that_the_compiled_function_gives_the_interpreted_values(tmp_path: Path) -> None:
    f = _function()
    g = compiled(ca, f, tmp_path)
    x, p = np.array([0.3, -1.2, 2.0]), np.array([1.5, -0.25])
    for ours, theirs in zip(g(x, p), f(x, p), strict=True):
        np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), rtol=1e-14)


@needs_compiler
def test_that_a_source_is_compiled_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    compiled(ca, _function(), tmp_path)
    (library,) = tmp_path.glob("f_*.so")
    monkeypatch.setenv("CC", "no-such-compiler")  # a second build would fail
    compiled(ca, _function(), tmp_path)
    assert list(tmp_path.glob("f_*.so")) == [library]
    other = ca.Function("f", [ca.SX.sym("y")], [ca.SX.sym("y") * 0 + 1])  # another source
    with pytest.raises(InvalidValue):
        compiled(ca, other, tmp_path)


def test_that_a_missing_compiler_is_one_line_naming_the_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CC", "no-such-compiler")
    with pytest.raises(InvalidValue) as raised:
        compiled(ca, _function(), tmp_path)
    message = str(raised.value)
    assert len(message.splitlines()) == 1
    assert (
        message == "controller.nmpc.jit: got True, expected a C compiler on PATH (no-such-compiler)"
    )
