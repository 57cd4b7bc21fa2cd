"""Frozen, validated config types and the one TOML loader.

Config is read only at a process edge: `load_toml(path)` gives a plain dict, `from_dict(cls, d)`
builds a frozen dataclass (recursively), and every dataclass validates itself in
`__post_init__`. A bad value raises `ConfigError` whose message names the dotted field path and
the bound, e.g. ``vehicle.J: inertia must be symmetric (J[1,2]=0.3871 vs J[2,1]=0.871)``.

Array fields are stored as read-only `numpy` arrays; scalar fields as `float`/`int`/`str`/`bool`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


class ConfigError(ValueError):
    """A config value is missing, of the wrong type, or out of bounds; the message names it."""


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a syntax error becomes a `ConfigError` naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such config file") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:  # (not UTF-8: unnamed before)
        raise ConfigError(f"{p}: {exc}") from exc
    except OSError as exc:  # a directory, no permission, ...
        raise ConfigError(f"{p}: {exc.strerror or exc}") from exc


def frozen_array(value: Any, where: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Convert to a read-only float array, checking shape and finiteness."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: expected numbers, got {value!r}") from exc
    if shape is not None and a.shape != shape:
        raise ConfigError(f"{where}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{where}: values must be finite, got {value!r}")
    a.setflags(write=False)
    return a


def require(cond: bool, where: str, msg: str) -> None:
    """Raise `ConfigError(f"{where}: {msg}")` unless `cond`."""
    if not cond:
        raise ConfigError(f"{where}: {msg}")


def positive(x: float, where: str, *, allow_zero: bool = False) -> None:
    """Check a finite scalar is > 0 (or >= 0)."""
    ok = math.isfinite(x) and (x >= 0.0 if allow_zero else x > 0.0)
    require(ok, where, f"must be {'>=' if allow_zero else '>'} 0, got {x!r}")


def in_range(x: float, lo: float, hi: float, where: str) -> None:
    """Check lo <= x <= hi."""
    require(math.isfinite(x) and lo <= x <= hi, where, f"must be in [{lo}, {hi}], got {x!r}")


def check_inertia(J: np.ndarray, where: str) -> None:
    """An inertia must be symmetric, positive definite and satisfy the triangle inequality."""
    require(J.shape == (3, 3), where, f"inertia must be 3x3, got shape {J.shape}")
    scale = float(np.max(np.abs(J)))
    for i, j in ((0, 1), (0, 2), (1, 2)):
        require(
            abs(J[i, j] - J[j, i]) <= 1e-9 * max(scale, 1e-300),
            where,
            f"inertia must be symmetric (J[{i},{j}]={J[i, j]:.6g} vs J[{j},{i}]={J[j, i]:.6g})",
        )
    ev = np.linalg.eigvalsh(J)
    require(bool(ev[0] > 0.0), where, f"inertia must be positive definite (eigenvalues {ev})")
    a, b, c = ev
    require(a + b >= c * (1 - 1e-9), where, f"principal moments {ev} violate a + b >= c")


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return from_dict(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is np.ndarray:
        return frozen_array(value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build frozen dataclass `cls` from a (TOML) dict; unknown keys and bad types are errors.

    Fields absent from `data` take their defaults; a missing field without default is an error.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    prefix = f"{where}." if where else ""
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown field (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        path = f"{prefix}{f.name}"
        if f.name in data:
            kwargs[f.name] = _convert(hints[f.name], data[f.name], path)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{path}: missing required field")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        msg = str(exc)
        if where and not msg.startswith(where):
            raise ConfigError(f"{prefix}{msg}") from None
        raise


def to_dict(obj: Any) -> Any:
    """Inverse of `from_dict` for logging/JSON: dataclasses -> dicts, arrays -> lists."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def arg_number(kind: type = float, *, minimum: float = 0.0, allow_min: bool = False,
               what: str = "a number") -> Callable[[str], Any]:
    """An argparse `type=` for a finite number > minimum (>= with `allow_min`): a bad value is
    argparse's one-line error naming the flag, not a traceback or a silently accepted NaN."""
    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not (math.isfinite(v) and (v >= minimum if allow_min else v > minimum)):
            raise argparse.ArgumentTypeError(
                f"must be {what} {'>=' if allow_min else '>'} {minimum:g}, got {text!r}")
        return v

    return parse
