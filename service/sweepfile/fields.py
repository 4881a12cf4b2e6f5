"""The sweep file's field types and the validators they share (docs/sweep-file.md).

Matrices written as rows (a scalar for a 1x1), labels without control or bidirectional
characters, a system's loss, the ranges and lists of theta, of a sweep by rate's target
rates and of a template's parameters, and the rules of strictly increasing values. The
sections of the document (``service.sweepfile.document``) and the templates
(``service.sweepfile.templates``) are built of these.
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Annotated, Any, Generic, Literal, TypeVar, Union

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    StrictFloat,
    Tag,
    model_validator,
)

from service.sweepfile.faults import Fault, _Faults
from workers.errors import ArgumentError
from workers.problem import CriticalLossError, Problem, check_loss

__all__ = ["Range", "ThetaRange", "RateRange", "ParameterRange", "PARAMETER_DIGITS"]


PARAMETER_DIGITS = 12
"""Parameter values are kept to this many significant digits, so that the eleven
values of a range from 1.0 to 1.5 are 1.0, 1.05, ..., 1.3, ... exactly as written, select
by ``sel(a=1.3)``, and their labels name them exactly."""


def _as_rows(value: Any) -> Any:
    """A scalar becomes [[value]]; numpy arrays become lists; 1-D lists are refused."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [[value]]
    if isinstance(value, list) and value and all(
        isinstance(entry, (int, float)) and not isinstance(entry, bool) for entry in value
    ):
        raise ValueError(
            "must be a list of rows; write a column as [[0.1], [0.1]] and a row as [[1, 0]]"
        )
    return value


Matrix = Annotated[list[list[StrictFloat]], BeforeValidator(_as_rows)]


def _positive_finite(value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"must be finite and > 0, got {value!r}")
    return value


def _lossless(loss) -> bool:
    # a lossless system's document is written as before the field existed: the sweep
    # files of stores laid out then still match theirs, so those stores resume
    return isinstance(loss, (int, float)) and loss == 0


def _checked_loss(loss: float) -> float:
    try:
        return check_loss(loss)
    except ArgumentError as error:
        raise ValueError(str(error).removeprefix("loss: ")) from None


def _check_critical(model, loss: float) -> None:
    """Refuse a loss at or beyond the critical drop probability 1/rho(A)^2 of ``model``."""
    try:
        Problem(model, 1.0, loss=loss)
    except CriticalLossError as error:
        raise _Faults([Fault("loss", str(error).removeprefix("loss: "))]) from None


_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]")
"""Control characters (C0, DEL, C1) and the bidirectional marks, embeddings, overrides
and isolates: a label or name holding one would print, store or display as something
it is not (an HDF5 attribute cannot hold a NUL; a U+202E turns the rest of a line)."""


def _printable(text: str) -> str:
    found = _UNPRINTABLE.search(text)
    if found:
        raise ValueError(f"must not hold control or bidirectional characters: U+{ord(found.group()):04X} "
                         f"at position {found.start()}")
    return text


Text = Annotated[str, AfterValidator(_printable)]
"""A label or name: text without control or bidirectional characters."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _check_range(interval) -> None:
    """Refuse a range whose ``stop`` is below its ``start``, or whose values would repeat."""
    if interval.stop < interval.start:
        raise _Faults([Fault("stop", f"must be >= start ({interval.start!r}), got {interval.stop!r}")])
    if interval.stop == interval.start and interval.num > 1:
        raise _Faults([Fault("num", "must be 1 when start == stop (the values would repeat)")])


def _rounded(value: float) -> float:
    return float(f"{value:.{PARAMETER_DIGITS}g}")


def _format(value: float) -> str:
    return f"{value:.{PARAMETER_DIGITS}g}"


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value!r}")
    return value


def _at_most_one(value: float) -> float:
    if not value <= 1:
        raise ValueError(f"must be <= 1 (attempts a step), got {value!r}")
    return value


Price = Annotated[float, AfterValidator(_positive_finite)]
"""A theta value: finite and > 0."""

RateValue = Annotated[float, AfterValidator(_positive_finite), AfterValidator(_at_most_one)]
"""A target rate: in (0, 1]."""

ParameterValue = Annotated[float, AfterValidator(_finite)]
"""A plant parameter's value: finite; zero or negative too (a pole at -1.1)."""

D = TypeVar("D")
"""The kind of value a range runs over: a price, a rate or a plant parameter."""


class Range(_Section, Generic[D]):
    """``num`` values from ``start`` to ``stop`` inclusive, evenly spaced or geometric.

    One type for theta, a sweep by rate's target rates and a template's parameters:
    ``D`` is the value's own rule (``Price``, ``RateValue``, ``ParameterValue``), checked
    on ``start`` and ``stop``. A geometric range starts above 0.
    """

    start: D
    stop: D
    num: int = Field(ge=1, le=10**7)
    spacing: Literal["linear", "log"] = "linear"

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        _check_range(self)
        if self.spacing == "log" and self.start <= 0:
            raise _Faults([Fault("start", f"must be > 0 with log spacing, got {self.start!r}")])
        return self

    def values(self) -> np.ndarray:
        """The values, shape (num,)."""
        if self.num == 1:
            return np.array([self.start])
        if self.spacing == "log":
            return np.geomspace(self.start, self.stop, self.num)
        return np.linspace(self.start, self.stop, self.num)


# named, so that the schema (and OpenAPI) names each range by its values
class ThetaRange(Range[Price]):
    """Theta values from ``start`` to ``stop``, each finite and > 0."""


class RateRange(Range[RateValue]):
    """Target rates from ``start`` to ``stop`` as a theta range gives prices; each in (0, 1]."""


class ParameterRange(Range[ParameterValue]):
    """A plant parameter's values from ``start`` to ``stop``, zero or negative too (a pole at
    -1.1) unless geometric; kept to ``PARAMETER_DIGITS`` significant digits
    (``service.sweepfile.templates``)."""

    num: int = Field(ge=1, le=10**6)


def _increasing_list(name: str, allowed: Callable[[float], bool], rule: str) -> Any:
    """A list of ``name`` values, each finite and ``allowed`` (else a fault saying it must
    be ``rule``), strictly increasing: the coordinate is a monotonic index for nearest
    selection."""
    def check(values: list[float]) -> list[float]:
        faults = []
        for index, value in enumerate(values):
            if not (math.isfinite(value) and allowed(value)):
                faults.append(Fault(f"[{index}]", f"must be {rule}, got {value!r}"))
            elif index > 0 and math.isfinite(values[index - 1]) and value <= values[index - 1]:
                faults.append(Fault(f"[{index}]", f"must be greater than {name}[{index - 1}] "
                                         "(values must be strictly increasing)"))
        if faults:
            raise _Faults(faults)
        return values

    return Annotated[
        list[StrictFloat],
        BeforeValidator(lambda value: value.tolist() if isinstance(value, np.ndarray) else value),
        Field(min_length=1),
        AfterValidator(check),
    ]


def _theta_kind(value: Any) -> str:
    return "list" if isinstance(value, (list, tuple, np.ndarray)) else "range"


ThetaList = _increasing_list("theta", lambda value: value > 0, "finite and > 0")
Theta = Annotated[
    Union[Annotated[ThetaRange, Tag("range")], Annotated[ThetaList, Tag("list")]],
    Discriminator(_theta_kind),
]


Rate = Annotated[
    Union[Annotated[RateRange, Tag("range")],
          Annotated[_increasing_list("rate", lambda value: 0 < value <= 1, "in (0, 1] (attempts a step)"),
                    Tag("list")]],
    Discriminator(_theta_kind),
]
"""A sweep by rate's target rates (docs/model.md section 11): a list or a range like theta's."""


def _parameter_list(values: list[float]) -> list[float]:
    faults, seen = [], {}
    for index, value in enumerate(values):
        if not math.isfinite(value):
            faults.append(Fault(f"[{index}]", f"must be finite, got {value!r}"))
            continue
        rounded = _rounded(value)
        if rounded in seen:
            faults.append(Fault(f"[{index}]", f"repeats [{seen[rounded]}] ({_format(rounded)}; "
                                              f"values count to {PARAMETER_DIGITS} significant digits)"))
        seen.setdefault(rounded, index)
    if faults:
        raise _Faults(faults)
    return [_rounded(value) for value in values]


ParameterList = Annotated[
    list[StrictFloat],
    BeforeValidator(lambda value: value.tolist() if isinstance(value, np.ndarray) else value),
    Field(min_length=1),
    AfterValidator(_parameter_list),
]
ParameterValues = Annotated[
    Union[Annotated[ParameterRange, Tag("range")], Annotated[ParameterList, Tag("list")]],
    Discriminator(_theta_kind),
]


def _unique_policies(policies: list[str] | None) -> list[str] | None:
    faults = [
        Fault(f"[{index}]", f"duplicate policy {policy!r}")
        for index, policy in enumerate(policies or ())
        if policy in policies[:index]
    ]
    if faults:
        raise _Faults(faults)
    return policies


def _strictly_increasing(values: list) -> list:
    """Refuse values that do not increase strictly (each is a coordinate, selected by value)."""
    faults = [Fault(f"[{index}]", f"must be greater than the value before it, {values[index - 1]!r} "
                                  "(values must be strictly increasing)")
              for index in range(1, len(values)) if values[index] <= values[index - 1]]
    if faults:
        raise _Faults(faults)
    return values


def _positive_budgets(values: list[float]) -> list[float]:
    faults = [Fault(f"[{index}]", f"must be finite and > 0 (transmissions a step), got {value!r}")
              for index, value in enumerate(values) if not (math.isfinite(value) and value > 0)]
    if faults:
        raise _Faults(faults)
    return _strictly_increasing(values)
