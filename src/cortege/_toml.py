"""TOML text of a nested dict: the inverse of :func:`tomllib.loads` on the values a scenario holds.

The standard library reads TOML but does not write it; :func:`dumps` writes the subset a
scenario or a sweep spec needs (TOML 1.0.0, https://toml.io/en/v1.0.0): strings, booleans,
integers, floats (``inf``/``nan`` included), arrays, tables and arrays of tables.  It guarantees
``tomllib.loads(dumps(d)) == d`` for every dict ``d`` of those types with ``str`` keys and no
``None`` (TOML has no null: a ``None`` value is refused, with its key path).  Dates and times
are not written (no scenario has one).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import numpy as np

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
# TOML basic strings may hold any character but ", \ and the control characters other than tab
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def dumps(data: Mapping) -> str:
    """``data`` as a TOML document: plain keys first, then each table (``[a.b]``) and array of
    tables (``[[a]]``) under its full dotted name.  Raises TypeError for a value TOML cannot hold,
    naming its key path."""
    lines: list[str] = []
    _table(data, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table_array(value) -> bool:
    return isinstance(value, (list, tuple)) and len(value) > 0 and all(isinstance(v, Mapping) for v in value)


def _table(data: Mapping, path: tuple[str, ...], lines: list[str]) -> None:
    nested = []
    for key, value in data.items():
        if not isinstance(key, str):
            raise TypeError(f"TOML keys are strings; {'.'.join(path + (repr(key),))} is a {type(key).__name__}")
        if isinstance(value, Mapping) or _is_table_array(value):
            nested.append((key, value))
        else:
            lines.append(f"{_key(key)} = {_value(value, path + (key,))}")
    for key, value in nested:
        sub = path + (key,)
        name = ".".join(_key(k) for k in sub)
        if isinstance(value, Mapping):
            if not value or any(not (isinstance(v, Mapping) or _is_table_array(v)) for v in value.values()):
                lines += ["", f"[{name}]"]  # a table of only tables needs no header of its own
            _table(value, sub, lines)
        else:
            for item in value:
                lines += ["", f"[[{name}]]"]
                _table(item, sub, lines)


def _key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _string(key)


def _string(text: str) -> str:
    out = []
    for ch in text:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(value, path: tuple[str, ...]) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)  # shortest round-tripping form; always has '.' or 'e' ('1.0', '2e-05')
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v, path + (str(i),)) for i, v in enumerate(value)) + "]"
    if isinstance(value, Mapping):  # a table inside an array: an inline table
        return "{" + ", ".join(f"{_key(str(k))} = {_value(v, path + (str(k),))}" for k, v in value.items()) + "}"
    where = ".".join(path)
    if value is None:
        raise TypeError(f"TOML has no null: {where} is None; leave the key out instead")
    raise TypeError(f"cannot write {where} ({type(value).__name__}) as TOML")
