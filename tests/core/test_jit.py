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


def _tuple_kernel(R, b, dt, n):
    return (R[0] * b[0] + R[4] * b[1] + R[8] * b[2]) * dt + n, (b[2], b[1], b[0])


def test_entry_point_gives_the_dispatchers_results_and_bad_arguments_fall_back_or_raise():
    if not jit.wanted():
        pytest.skip("numba not installed or GEOL1_JIT=0")
    import numpy as np
    from numba import types as nt

    U, f8 = nt.UniTuple, nt.float64
    k = jit.compile_kernel(_tuple_kernel, (U(f8, 9), U(f8, 3), f8, nt.int64))
    assert jit.entry_point(k) is not None
    call = jit.tolerant(k)
    rng = np.random.default_rng(3)
    for _ in range(200):
        R = tuple(float(v) for v in rng.normal(size=9))
        b = tuple(float(v) for v in rng.normal(size=3))
        dt, n = float(rng.uniform(1e-4, 1e-2)), int(rng.integers(-5, 5))
        assert call(R, b, dt, n) == k(R, b, dt, n) == _tuple_kernel(R, b, dt, n)
    R, b = (1.0,) * 9, (0.5, -0.25, 2.0)
    # not the signature's types: converted by the dispatcher path, as before
    assert call(list(R), np.array(b), 1e-3, 2) == _tuple_kernel(R, b, 1e-3, 2)
    assert call(R, (0, 1, 2), 1e-3, 2) == _tuple_kernel(R, (0.0, 1.0, 2.0), 1e-3, 2)
    for bad in ((0.5, -0.25), (0.5, -0.25, 2.0, 9.0), None, "abc"):  # wrong lengths and types: an error
        with pytest.raises((TypeError, ValueError)):
            call(R, bad, 1e-3, 2)


def test_no_entry_point_for_array_arguments_or_lazy_kernels():
    if not jit.wanted():
        pytest.skip("numba not installed or GEOL1_JIT=0")
    import numpy as np
    from numba import types as nt

    arr = jit.compile_kernel(_kernel_arr, (nt.float64[::1], nt.float64))
    assert jit.entry_point(arr) is None  # arrays are unboxed unchecked: the dispatcher checks them
    assert jit.tolerant(arr)(np.array([1.0, 2.0]), 3.0) == 9.0
    lazy = jit.compile_kernel(_kernel)
    assert jit.entry_point(lazy) is None  # no signature yet


def _kernel_arr(a, s):
    return (a[0] + a[1]) * s
