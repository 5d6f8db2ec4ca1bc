"""Argument checks shared by the public constructors: one message format for every field."""

from __future__ import annotations

import math

import numpy as np

#: Largest number of recorded floats a scenario's run may allocate (8 bytes each: 2 GiB), refused
#: before any work starts; :func:`cortege.simulator.simulate` refuses twice this (its own count).
MAX_RECORDED_VALUES = 2**28


def _requirement(minimum: float | None, strict: bool) -> str:
    return "finite" if minimum is None else f"finite and {'>' if strict else '≥'} {minimum:g}"


def finite_number(value, name: str, minimum: float | None = 0.0, strict: bool = True, prefix: str = "") -> float:
    """``float(value)``, or a ValueError naming the field: not a number, not finite, or below
    ``minimum`` (at or below it when ``strict``); ``minimum=None`` asks only for a finite number.
    ``prefix`` qualifies the name in the message (e.g. ``"delay "``)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{prefix}`{name}` must be a number; got {value!r}.") from None
    if not math.isfinite(x) or (minimum is not None and (x < minimum or (strict and x == minimum))):
        raise ValueError(f"{prefix}`{name}` must be {_requirement(minimum, strict)}; got {value!r}.")
    return x


def finite_array(value, name: str, minimum: float | None = 0.0, strict: bool = True,
                 shape: tuple[int, ...] | None = None, prefix: str = "") -> np.ndarray:
    """:func:`finite_number` for every element: ``np.asarray(value, dtype=float)``, or a
    ValueError naming the field (not numbers, not of ``shape`` when it is given, or an element
    not finite or below ``minimum``), in the same format."""
    try:
        x = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{prefix}`{name}` must be numbers; got {value!r}.") from None
    if shape is not None and x.shape != tuple(shape):
        raise ValueError(f"{prefix}`{name}` must have shape {tuple(shape)}; got {x.shape}.")
    bad = ~np.isfinite(x)
    if minimum is not None:
        bad |= (x <= minimum) if strict else (x < minimum)
    if np.any(bad):
        shown = x.tolist() if x.size <= 8 else f"{float(x[bad].flat[0])!r} at index {tuple(int(i) for i in np.argwhere(bad)[0])}"
        raise ValueError(f"{prefix}`{name}` must be {_requirement(minimum, strict)}; got {shown}.")
    return x
