"""Optional numba compilation of the float kernels on the 1 kHz paths (the plant's RK4 step, the
onboard estimator and L1 ticks), written once for all of them.

A kernel is a plain-Python function over floats and float tuples. `compile_kernel(fn, sig)`
returns numba's nopython compilation of it (cached next to its source, no fastmath: the same IEEE
operations in the same order, so each user's test holds compiled == interpreted), or None when
numba is not installed, the environment sets GEOL1_JIT=0, or compilation fails (e.g. no
writable cache location) — the caller then keeps the interpreted kernel. `tolerant(kernel)` lets
callers that pass lists or arrays use a compiled kernel with an explicit signature (they are
converted to float tuples on numba's TypeError) and calls a scalar-and-tuple signature's compiled
code without numba's type dispatch (`entry_point`). `# not in paper`: an implementation choice.
"""

from __future__ import annotations

import os
from typing import Any, Callable

ENV = "GEOL1_JIT"  # "0": interpreted kernels everywhere (same results)


def wanted() -> bool:
    """Whether compilation is allowed here (numba installed and GEOL1_JIT is not "0")."""
    if os.environ.get(ENV, "1") == "0":
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def compile_kernel(fn: Callable, sig: Any = None, **options: Any) -> Callable | None:
    """numba.njit(sig, cache=True, **options)(fn), or None where that is not wanted or fails."""
    if not wanted():
        return None
    import numba

    try:
        if sig is None:
            return numba.njit(cache=True, **options)(fn)
        return numba.njit(sig, cache=True, **options)(fn)
    except Exception:  # noqa: BLE001 -- any compile failure: the interpreted kernel runs
        return None


def _as_floats(a: Any) -> Any:
    if isinstance(a, (bool, int, float)):
        return a
    try:
        return tuple(float(v) for v in a)
    except TypeError:  # a nested tuple (e.g. compiled gains): as it is
        return a


def _checked_unbox(t: Any) -> bool:
    """Does numba's unboxing of a value of type `t` check the value (scalars, tuples of them)?
    Arrays are unboxed unchecked (an int64 or a strided array read as the compiled layout)."""
    from numba.core import types as nt

    if isinstance(t, (nt.Float, nt.Integer, nt.Boolean)):
        return True
    if isinstance(t, nt.BaseTuple):
        return all(_checked_unbox(e) for e in t.types)
    return False


def entry_point(kernel: Any) -> Callable | None:
    """The compiled code of a kernel with one explicit signature of scalars and tuples, called
    without numba's per-call type dispatch (~1 us of a ~2.3 us call of the estimator's kernel
    here); None when that is not safe (no or several signatures, an array argument). Values of
    the wrong type or tuples of the wrong length raise TypeError or ValueError as they are
    unboxed, before the compiled code runs."""
    sigs = getattr(kernel, "signatures", None)
    if not sigs or len(sigs) != 1:
        return None
    try:
        if not all(_checked_unbox(t) for t in sigs[0]):
            return None
        return kernel.overloads[sigs[0]].entry_point
    except Exception:  # noqa: BLE001 -- another numba's internals: keep the dispatcher
        return None


def tolerant(kernel: Callable) -> Callable:
    """`kernel`, retried with sequence arguments as float tuples when numba refuses their types.

    Through `entry_point` when the kernel has one (the arguments of its signature's types, as the
    1 kHz callers pass them), else or on its TypeError/ValueError through numba's dispatcher: the
    same compiled code either way."""
    entry = entry_point(kernel)

    def call(*args: Any) -> Any:
        try:
            return kernel(*args)
        except TypeError:
            return kernel(*(_as_floats(a) for a in args))

    if entry is None:
        call.__wrapped__ = kernel  # type: ignore[attr-defined]
        return call

    def call_entry(*args: Any) -> Any:
        try:
            return entry(*args)
        except (TypeError, ValueError):  # not the signature's types: as `call`
            return call(*args)

    call_entry.__wrapped__ = kernel  # type: ignore[attr-defined]
    return call_entry
