"""geol1.jit: optional compilation of float kernels, one switch for the whole stack."""

from __future__ import annotations

import math

import pytest

from geol1 import jit


def _kernel(x, a):
    return (x[0] * a + math.sin(x[1]), x[2] / a)


def test_disabled_by_environment(monkeypatch):
    monkeypatch.setenv(jit.ENV, "0")
    assert not jit.wanted()
    assert jit.compile_kernel(_kernel) is None


def test_compiled_equals_interpreted_and_tolerates_lists():
    if not jit.wanted():
        pytest.skip("numba not installed or GEOL1_JIT=0: nothing to compile")
    from numba import types as nt

    k = jit.compile_kernel(_kernel, (nt.UniTuple(nt.float64, 3), nt.float64))
    assert k is not None
    x = (0.3, -1.2, 7.0)
    assert k(x, 1.7) == _kernel(x, 1.7)  # bit for bit: no fastmath
    with pytest.raises(TypeError):
        k([0.3, -1.2, 7.0], 1.7)  # an explicit signature refuses lists ...
    assert jit.tolerant(k)([0.3, -1.2, 7.0], 1.7) == _kernel(x, 1.7)  # ... the wrapper converts them


def test_a_failing_compile_gives_none():
    if not jit.wanted():
        pytest.skip("numba not installed or GEOL1_JIT=0")

    def not_compilable(x):
        return {"a": object()}[x]

    from numba import types as nt

    assert jit.compile_kernel(not_compilable, (nt.unicode_type,)) is None
