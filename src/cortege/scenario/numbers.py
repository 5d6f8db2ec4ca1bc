"""The one place scenario numbers are validated: every numeric field is built on these types.

A number in a scenario must be written as a number: text (``"0.5"``), a boolean and
nan/inf are refused with a message saying so, before pydantic's own checks (bounds,
int-ness) apply.  :class:`_Model` is the base of every section: unknown keys are
refused and a validated section is frozen.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from pydantic_core import PydanticCustomError

from ..checks import MAX_RECORDED_VALUES  # noqa: F401 - re-exported: the limit's one place is cortege.checks

#: Largest number of integration steps a scenario may ask for.
MAX_STEPS = 10**9

#: Error types of a number written as text or a boolean (reported without a "(got …)" suffix).
_NOT_A_NUMBER = ("number_is_string", "number_is_bool")


def _no_text(value: Any) -> Any:
    """Refuse strings, booleans and nan/inf where a number is due; pass everything else to pydantic.

    Ints stay valid for float fields and integral floats (3.0, as a sweep writes them) for
    int fields; pydantic's own checks then apply unchanged.  (Non-finite values are refused
    here because a field's bounds, applied after this validator, would otherwise report nan
    as "not greater than 0".)
    """
    if isinstance(value, float) and not math.isfinite(value):
        raise PydanticCustomError("finite_number", "Input should be a finite number")
    if isinstance(value, bool):
        raise PydanticCustomError("number_is_bool", "must be a number, not a boolean ({value})",
                                  {"value": str(value).lower()})
    if isinstance(value, str):
        try:
            float(value)
            fix = "; remove the quotes"
        except ValueError:
            fix = ""
        raise PydanticCustomError("number_is_string", "must be a number, not a string ({value})" + fix,
                                  {"value": repr(value)})
    return value


#: Every numeric field of a scenario is built on these two: a number, never its text.
Number = Annotated[float, BeforeValidator(_no_text)]
Integer = Annotated[int, BeforeValidator(_no_text)]
Finite = Annotated[Number, Field(allow_inf_nan=False)]
Positive = Annotated[Number, Field(gt=0, allow_inf_nan=False)]
Pair = tuple[Finite, Finite]


class _Model(BaseModel):
    """Base of every scenario section: unknown keys are errors, validated values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)
