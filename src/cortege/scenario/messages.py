"""Turning pydantic's :class:`~pydantic.ValidationError` into cortege's one-line
``section.field: problem`` messages.

pydantic reports a location such as ``("reference", "circle", "radius")`` or
``("design", "gain", "list[function-after[...]]", 1)``; :func:`_format_error` writes it as
``reference.radius`` / ``design.gain[1]`` (dropping the kind and union-branch tags),
suggests the closest valid key for a typo and names the valid kinds for an unknown
``kind``.  :func:`_drop_other_branches` keeps, of a union's errors, only the branch that
says what to fix; :func:`format_validation_error` joins what is left into one line,
typos first.
"""

from __future__ import annotations

import difflib
import re
from typing import Any

from pydantic import BaseModel, ValidationError

from .numbers import _NOT_A_NUMBER
from .root import Scenario
from .safety import _OBSTACLE_KINDS
from .sections import _DELAY_KINDS, _NOISE_KINDS, _REFERENCE_KINDS

#: section name → its kinds (the tag pydantic puts after the section in a location)
_KINDS = {"reference": _REFERENCE_KINDS, "noise": _NOISE_KINDS, "delay": _DELAY_KINDS, "obstacles": _OBSTACLE_KINDS}


def _section_of(loc: tuple, i: int) -> str:
    """The last named (non-index) part of ``loc`` before position i ('' when none)."""
    names = [p for p in loc[:i] if isinstance(p, str)]
    return names[-1] if names else ""


def _fields_at(loc: tuple, data: Any) -> list[str]:
    """Valid keys of the model reached by following ``loc`` through ``Scenario``."""
    model: Any = Scenario
    node = data
    for i, part in enumerate(loc):
        if isinstance(part, int):
            node = node[part] if isinstance(node, list) and part < len(node) else None
            continue
        if model is None:
            return []
        field = model.model_fields.get(part)
        if field is None:
            kinds = _KINDS.get(_section_of(loc, i), {})
            if part in kinds:
                model = kinds[part]
                continue
            return []
        node = node.get(part) if isinstance(node, dict) else None
        ann = field.annotation
        model = None
        for cand in (ann, *getattr(ann, "__args__", ())):
            for sub in (cand, *getattr(cand, "__args__", ())):
                if isinstance(sub, type) and issubclass(sub, BaseModel):
                    model = sub
        if part in _KINDS and isinstance(node, dict) and node.get("kind") in _KINDS[part]:
            model = _KINDS[part][node["kind"]]
    return list(model.model_fields) if model is not None else []


def _is_branch(part: Any) -> bool:
    """True for the tag pydantic puts in a location for one branch of a union (``list[...]``, ``ShapeSpec``)."""
    return isinstance(part, str) and re.fullmatch(r"[a-z][a-z0-9_]*", part) is None


def _drop_other_branches(errors: list[dict]) -> list[dict]:
    """``errors`` minus those from the other branches of a union where a number was written as text.

    ``gain = [1, "2"]`` fails ``list[float]`` at gain[1] (the quotes) and ``list[list[float]]`` at
    every item (not a list); only the first says what to fix.
    """
    text = [(tuple(e["loc"][:i]), part) for e in errors if e["type"] in _NOT_A_NUMBER
            for i, part in enumerate(e["loc"]) if _is_branch(part)]
    return [e for e in errors
            if not any(tuple(e["loc"][:len(pre)]) == pre and len(e["loc"]) > len(pre) and e["loc"][len(pre)] != tag
                       for pre, tag in text)]


def _format_error(err: dict, data: dict) -> str:
    loc = tuple(err["loc"])
    shown = ""
    for i, part in enumerate(loc):
        if isinstance(part, int):
            shown += f"[{part}]"
        elif _is_branch(part):
            continue
        elif not (i > 0 and part in _KINDS.get(_section_of(loc, i), {})):  # the kind's tag, not a key
            shown += ("." if shown else "") + str(part)
    if err["type"] == "extra_forbidden":
        key = str(loc[-1])
        valid = _fields_at(loc[:-1], data)
        near = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
        hint = f"; did you mean '{near[0]}'?" if near else (f"; valid keys: {', '.join(valid)}" if valid else "")
        return f"{shown}: unknown key '{key}'{hint}"
    if err["type"] == "missing":
        return f"{shown}: required field is missing"
    if err["type"] == "union_tag_invalid":
        kinds = _KINDS.get(_section_of(loc, len(loc)), _REFERENCE_KINDS)
        return f"{shown}: unknown kind {err.get('input', {}).get('kind')!r}; use one of {', '.join(kinds)}"
    if err["type"] in _NOT_A_NUMBER:
        return f"{shown}: {err['msg']}"  # the message already quotes the value
    msg = err["msg"].removeprefix("Value error, ")
    got = err.get("input")
    if err["type"] == "literal_error" and isinstance(got, str):  # a choice misspelt: name the nearest
        choices = re.findall(r"'([^']*)'", str(err.get("ctx", {}).get("expected", "")))
        near = difflib.get_close_matches(got, choices, n=1, cutoff=0.6)
        if near:
            return f"{shown}: {msg} (got {got!r}); did you mean {near[0]!r}?"
    suffix = f" (got {got!r})" if got is not None and not isinstance(got, (dict, list)) else ""
    return f"{shown}: {msg}{suffix}" if shown else f"{msg}{suffix}"


def format_validation_error(exc: ValidationError, data: dict, source: str) -> str:
    """``source: first problem (and N more: …)``: typos first, then numbers written as text, then the rest."""
    errors = sorted(_drop_other_branches(exc.errors()),  # typos first, then numbers written as text
                    key=lambda e: (e["type"] != "extra_forbidden", e["type"] not in _NOT_A_NUMBER))
    messages = list(dict.fromkeys(_format_error(e, data) for e in errors))  # one union can repeat one message
    more = f" (and {len(messages) - 1} more: {'; '.join(messages[1:])})" if len(messages) > 1 else ""
    return f"{source}: {messages[0]}{more}"
