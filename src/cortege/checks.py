"""Argument checks shared by the public constructors: one message format for every field."""

from __future__ import annotations

import math


def finite_number(value, name: str, minimum: float | None = 0.0, strict: bool = True, prefix: str = "") -> float:
    """``float(value)``, or a ValueError naming the field: not a number, not finite, or below
    ``minimum`` (at or below it when ``strict``); ``minimum=None`` asks only for a finite number.
    ``prefix`` qualifies the name in the message (e.g. ``"delay "``)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{prefix}`{name}` must be a number; got {value!r}.") from None
    if minimum is None:
        if not math.isfinite(x):
            raise ValueError(f"{prefix}`{name}` must be finite; got {value!r}.")
    elif not math.isfinite(x) or x < minimum or (strict and x == minimum):
        raise ValueError(f"{prefix}`{name}` must be finite and {'>' if strict else '≥'} {minimum:g}; got {value!r}.")
    return x
