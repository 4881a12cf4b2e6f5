"""The sweep file of docs/sweep-file.md: its document model and its rules.

``load_spec`` turns a path, a mapping or JSON text into a ``SweepSpec`` or raises one
``SpecError`` that lists every fault, each named by its place in the document
(``systems[1].W: not symmetric``); with ``limits`` it also refuses a valid sweep over
them (``service.sweepfile.limits``).

A system of the file is either written out (``SystemSpec``) or a template over named
plant parameters (``SystemTemplate``, with expressions of ``workers.templates``). A
template expands into one system per point of its parameters' product grid; every
expanded system is validated as a hand-written one would be, and ``SweepSpec.systems``
lists them all, in file order, each labeled ``name[a=1.3,w=0.001]``. A system's
``loss`` is a number or an expression of its template's parameters.

Everything here is checked before anything is scheduled; the numerics never see an
invalid sweep, and never this module: ``SweepSpec.settings`` gives them the sweep as a
frozen ``workers.settings.Settings``.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple, Union

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    StrictBool,
    StrictFloat,
    StrictInt,
    Tag,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from service.sweepfile.faults import Fault, LimitError, SpecError, _Faults, _join, _LimitFaults
from service.sweepfile.limits import check_expansion, check_limits, value_iteration_faults
from storage.names import CHANNEL_DIMS, DIMS, LOSS, POINTS, QUERY_NAMES, SIZES, VARIABLES
from workers.channel import SCHEDULERS
from workers.model import DELAYS, PLANT_MATRICES, Plant, PlantError, derive
from workers.monte_carlo.best import ESTIMATORS
from workers.monte_carlo.laws import LAWS, POLICIES
from workers.errors import ArgumentError
from workers.problem import CriticalLossError, Problem, check_loss
from workers.settings import Channel, Settings
from workers.templates import IDENTITY, Expression, ExpressionError, Identity, parse

__all__ = [
    "SystemSpec",
    "SystemTemplate",
    "ParameterRange",
    "System",
    "ThetaRange",
    "ValueIterationSpec",
    "MonteCarloSpec",
    "ClosedLoopSpec",
    "ChannelSpec",
    "SweepSpec",
    "load_spec",
    "read_document",
    "MAX_NESTING",
    "MAX_CURVE_POINTS",
    "MAX_CHANNEL_POINTS",
    "MAX_NUMBER_LENGTH",
    "RESERVED_NAMES",
    "MIN_TOL",
    "PARAMETER_DIGITS",
]

MIN_TOL = 1e-14
"""The smallest ``value_iteration.tol``: J_high - J_low is a difference of sums of the
value function, whose rounding is above this."""

RESERVED_NAMES = frozenset({IDENTITY, LOSS, *SIZES, POINTS, *DIMS, *CHANNEL_DIMS, *VARIABLES, *QUERY_NAMES})
"""Names a parameter may not take: I, and the dims, coordinates and variables of the
dataset (``storage.names``; a parameter becomes a coordinate of that name), besides g<i>
and grid_e<i>, and the REST data route's own query parameters (``format``). ``loss`` is
a system's field, and a coordinate of that name; ``n_states``, ``n_inputs``, ``n_outputs`` and
``n_points`` are each system's sizes."""

_PARAMETER_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,49}")
_GRID_NAME = re.compile(r"g\d+|grid_e\d+")

MAX_CURVE_POINTS = 10_000
"""``monte_carlo.parameters`` at most: points per search curve (the default is 100)."""

PARAMETER_DIGITS = 12
"""Parameter values are kept to this many significant digits, so that the eleven
values of a range from 1.0 to 1.5 are 1.0, 1.05, ..., 1.3, ... exactly as written, select
by ``sel(a=1.3)``, and their labels name them exactly."""


# Tags of the unions; pydantic puts them into error locations, users never wrote them.
_THETA_TAGS = ("range", "list")
_SYSTEM_TAGS = ("system", "template")


def _is_tag(loc: tuple[str | int, ...], index: int) -> bool:
    item = loc[index]
    if index > 0 and item in _THETA_TAGS and isinstance(loc[index - 1], str):
        # theta's own tag, or a parameter's (systems[i].parameters.<name>.<tag>)
        if loc[index - 1] in ("theta", "rate") or (index > 1 and loc[index - 2] == "parameters"):
            return True
    return (item in _SYSTEM_TAGS and index > 1 and isinstance(loc[index - 1], int)
            and loc[index - 2] == "systems")


def _location(loc: tuple[str | int, ...]) -> str:
    parts: list[str] = []
    for index, item in enumerate(loc):
        if _is_tag(loc, index):
            continue
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(f".{item}" if parts else str(item))
    return "".join(parts)


def _faults_from(error: ValidationError) -> list[Fault]:
    faults = []
    for item in error.errors():
        loc = tuple(item["loc"])
        raised = item.get("ctx", {}).get("error")
        if isinstance(raised, _Faults):
            faults.extend(
                Fault(_join(_location(loc), sub.location), sub.reason) for sub in raised.faults
            )
        elif isinstance(raised, ValueError):
            # our own validators' messages, without pydantic's "Value error, " prefix
            faults.append(Fault(_location(loc), str(raised)))
        else:
            faults.append(Fault(_location(loc), item["msg"]))
    return faults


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


class SystemSpec(_Section):
    """One plant of the sweep: a label and the matrices of ``workers.model.Plant``.

    The matrices must pass ``Plant`` and ``derive``; a refusal is reported at
    ``systems[i].<matrix>``. Scalars are accepted for 1x1 matrices.
    """

    label: Text = Field(min_length=1, max_length=200)
    A: Matrix
    B: Matrix
    C: Matrix
    W: Matrix
    V: Matrix
    Q: Matrix
    R: Matrix
    loss: StrictFloat = Field(default=0.0, exclude_if=_lossless)

    _loss = field_validator("loss")(_checked_loss)

    @model_validator(mode="after")
    def _is_a_plant(self) -> SystemSpec:
        try:
            plant = self.plant
            # derive is cheap and catches Riccati failures that would sink every cell
            model = derive(plant)
        except PlantError as error:
            raise _Faults([Fault(error.matrix, error.reason)]) from None
        _check_critical(model, self.loss)
        return self

    @property
    def plant(self) -> Plant:
        """The ``Plant`` of these matrices (built anew: a Plant is cheap and immutable,
        and keeping none in the model keeps specs comparable and serializable)."""
        return Plant(**{name: getattr(self, name) for name in PLANT_MATRICES})

    @property
    def dims(self) -> tuple[int, int, int]:
        """(n, m, p): state, input and output dimensions."""
        return len(self.A), len(self.B[0]), len(self.C)


def _check_range(interval) -> None:
    """Refuse a range whose ``stop`` is below its ``start``, or whose values would repeat."""
    if interval.stop < interval.start:
        raise _Faults([Fault("stop", f"must be >= start ({interval.start!r}), got {interval.stop!r}")])
    if interval.stop == interval.start and interval.num > 1:
        raise _Faults([Fault("num", "must be 1 when start == stop (the values would repeat)")])


class ThetaRange(_Section):
    """``num`` values from ``start`` to ``stop`` inclusive, evenly spaced or geometric."""

    start: float
    stop: float
    num: int = Field(ge=1, le=10**7)
    spacing: Literal["linear", "log"] = "linear"

    _positive = field_validator("start", "stop")(_positive_finite)

    @model_validator(mode="after")
    def _ordered(self) -> ThetaRange:
        _check_range(self)
        return self

    def values(self) -> np.ndarray:
        """The theta values, shape (num,)."""
        if self.num == 1:
            return np.array([self.start])
        if self.spacing == "log":
            return np.geomspace(self.start, self.stop, self.num)
        return np.linspace(self.start, self.stop, self.num)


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



def _at_most_one(value: float) -> float:
    if not value <= 1:
        raise ValueError(f"must be <= 1 (attempts a step), got {value!r}")
    return value


class RateRange(ThetaRange):
    """Target rates from ``start`` to ``stop`` as a theta range gives prices; each in (0, 1]."""

    _rate = field_validator("start", "stop")(_at_most_one)


Rate = Annotated[
    Union[Annotated[RateRange, Tag("range")],
          Annotated[_increasing_list("rate", lambda value: 0 < value <= 1, "in (0, 1] (attempts a step)"),
                    Tag("list")]],
    Discriminator(_theta_kind),
]
"""A sweep by rate's target rates (docs/model.md section 11): a list or a range like theta's."""


def _axis_faults(data: Any) -> list[Fault]:
    """Exactly one of ``theta`` and ``rate``: a fault at the field otherwise."""
    if not isinstance(data, Mapping):
        return []
    given = [name for name in ("theta", "rate") if data.get(name) is not None]
    if not given:
        return [Fault("theta", "required: give theta (prices) or rate (target attempt rates)")]
    if len(given) == 2:
        return [Fault("rate", "give theta or rate, not both")]
    return []


# --- templates: systems over named plant parameters -------------------------------------

def _rounded(value: float) -> float:
    return float(f"{value:.{PARAMETER_DIGITS}g}")


def _format(value: float) -> str:
    return f"{value:.{PARAMETER_DIGITS}g}"


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value!r}")
    return value


class ParameterRange(_Section):
    """``num`` values of a plant parameter from ``start`` to ``stop`` inclusive.

    Like a theta range, but a parameter may be zero or negative (a pole at -1.1), except
    with ``spacing: "log"``. Values are kept to ``PARAMETER_DIGITS`` significant digits.
    """

    start: float
    stop: float
    num: int = Field(ge=1, le=10**6)
    spacing: Literal["linear", "log"] = "linear"

    _finite = field_validator("start", "stop")(_finite)

    @model_validator(mode="after")
    def _ordered(self) -> ParameterRange:
        _check_range(self)
        if self.spacing == "log" and self.start <= 0:
            raise _Faults([Fault("start", f"must be > 0 with log spacing, got {self.start!r}")])
        return self

    def values(self) -> np.ndarray:
        """The parameter's values, shape (num,)."""
        if self.num == 1:
            values = np.array([self.start])
        elif self.spacing == "log":
            values = np.geomspace(self.start, self.stop, self.num)
        else:
            values = np.linspace(self.start, self.stop, self.num)
        return np.array([_rounded(value) for value in values])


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


def _template_slot(value: Any) -> Any:
    """A template's matrix as written: a number, an expression, or rows of either."""
    if isinstance(value, np.ndarray):
        value = value.tolist()

    def entry(item: Any) -> bool:
        return isinstance(item, str) or (isinstance(item, (int, float)) and not isinstance(item, bool))

    if entry(value):
        return float(value) if not isinstance(value, str) else value
    if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
        for i, row in enumerate(value):
            for j, item in enumerate(row):
                if not entry(item):
                    raise _Faults([Fault(f"[{i}][{j}]", "must be a number or an expression (a string), "
                                                        f"got {json.dumps(item)}")])
        return [[float(item) if not isinstance(item, str) else item for item in row] for row in value]
    if isinstance(value, list) and value and all(entry(item) for item in value):
        raise ValueError("must be a list of rows; write a column as [[0.1], [0.1]] and a row as [[1, 0]]")
    raise ValueError("must be a number, an expression (a string such as \"w * I\") or a list of rows")


TemplateMatrix = Annotated[Union[float, str, list[list[Union[float, str]]]], BeforeValidator(_template_slot)]

# Each matrix's rows and columns, as (n, m, p) names: what the identity I must fit.
_SLOT_DIMS = {"A": ("n", "n"), "B": ("n", "m"), "C": ("p", "n"), "W": ("n", "n"),
              "V": ("p", "p"), "Q": ("n", "n"), "R": ("m", "m")}


@dataclass
class _Slot:
    """A compiled matrix of a template: a constant, entries, or one whole expression."""

    constant: np.ndarray | None = None
    entries: list | None = None          # rows of float | Expression
    whole: Expression | None = None
    size: int | None = None              # for a whole matrix expression: I's size


class SystemTemplate(_Section):
    """A system over named plant parameters; it expands to one system per grid point.

    Matrices hold numbers and expressions of ``workers.templates`` (an entry such as
    ``"a"``, or a whole matrix such as ``"w * I"``). ``parameters`` maps each name to
    a range or a list of values; the names form a product grid, the last varying
    fastest, and each point's system is labeled ``label[a=1.3,w=0.001]``. ``loss`` is a
    number or an expression of the parameters (``"q"``), in [0, 1) at every point.
    """

    label: Text = Field(min_length=1, max_length=200)
    A: TemplateMatrix
    B: TemplateMatrix
    C: TemplateMatrix
    W: TemplateMatrix
    V: TemplateMatrix
    Q: TemplateMatrix
    R: TemplateMatrix
    parameters: dict[str, ParameterValues]
    loss: Union[StrictFloat, str] = Field(default=0.0, exclude_if=_lossless)

    _slots: dict = PrivateAttr(default_factory=dict)
    _loss: Expression | None = PrivateAttr(default=None)

    @field_validator("loss")
    @classmethod
    def _loss_in_range(cls, loss: float | str) -> float | str:
        return loss if isinstance(loss, str) else _checked_loss(loss)

    @model_validator(mode="after")
    def _compile(self) -> SystemTemplate:
        faults = [fault for name in self.parameters for fault in _name_faults(name)]
        slots, used = {}, set()
        for matrix in PLANT_MATRICES:
            value = getattr(self, matrix)
            try:
                slots[matrix] = _compile_slot(value)
            except _Faults as error:
                faults.extend(Fault(_join(matrix, f.location), f.reason) for f in error.faults)
                continue
            expressions = list(_expressions(matrix, slots[matrix]))
            for location, expression in expressions:
                used |= expression.names
            faults += _unknown_names(expressions, self.parameters)
        loss_parsed = not isinstance(self.loss, str)
        if isinstance(self.loss, str):
            try:
                self._loss = parse(self.loss)
            except ExpressionError as error:
                faults.append(Fault("loss", str(error)))
            else:
                loss_parsed = True
                used |= self._loss.names
                faults += _unknown_names([("loss", self._loss)], self.parameters)
                if self._loss.is_matrix:
                    faults.append(Fault("loss", "must be a number, not a matrix (I stands for a matrix)"))
        if len(slots) == len(PLANT_MATRICES) and loss_parsed:  # all parsed: ``used`` is complete
            faults += [Fault(f"parameters.{name}", "not used by any matrix or the loss (its systems "
                                                   "would repeat)")
                       for name in self.parameters if name not in used]
        if not faults:
            faults += _size_identities(slots)
        if faults:
            raise _Faults(faults)
        self._slots = slots
        return self

    @property
    def count(self) -> int:
        """Systems it expands to: the product of its parameters' value counts."""
        return math.prod(values.num if isinstance(values, ParameterRange) else len(values)
                         for values in self.parameters.values())

    def __eq__(self, other: object) -> bool:
        # the fields determine the compiled matrices, whose arrays compare ambiguously
        if not isinstance(other, SystemTemplate):
            return NotImplemented
        return self.__dict__ == other.__dict__

    def points(self):
        """Each grid point as a dict name -> value, the last parameter varying fastest."""
        names = list(self.parameters)
        grids = [_values_of(self.parameters[name]) for name in names]
        for combination in itertools.product(*grids):
            yield dict(zip(names, (float(value) for value in combination)))

    def label_at(self, point: Mapping[str, float]) -> str:
        """The expanded system's label, e.g. ``pole[a=1.3,w=0.001]``."""
        if not point:
            return self.label
        return f"{self.label}[{','.join(f'{name}={_format(value)}' for name, value in point.items())}]"

    def matrices_at(self, point: Mapping[str, float]) -> dict[str, np.ndarray]:
        """The seven matrices at one grid point.

        Raises
        ------
        _Faults
            Where an expression cannot be evaluated there (e.g. a division by zero).
        """
        matrices, faults = {}, []
        for matrix, slot in self._slots.items():
            try:
                matrices[matrix] = _evaluate_slot(slot, point, matrix)
            except _Faults as error:
                faults.extend(error.faults)
        if faults:
            raise _Faults(faults)
        return matrices

    def loss_at(self, point: Mapping[str, float]) -> float:
        """The loss at one grid point.

        Raises
        ------
        _Faults
            Where it cannot be evaluated there, or falls outside [0, 1).
        """
        if self._loss is None:
            return self.loss
        try:
            return _checked_loss(float(self._loss.evaluate(point)))
        except (ExpressionError, ValueError) as error:
            raise _Faults([Fault("loss", str(error))]) from None


def _unknown_names(expressions, parameters) -> list[Fault]:
    """A fault for each (location, expression) that uses a name not among ``parameters``."""
    faults = []
    for location, expression in expressions:
        unknown = sorted(expression.names - set(parameters))
        if unknown:
            known = ", ".join(parameters) or "none"
            faults.append(Fault(location, f"unknown name{'s' if len(unknown) > 1 else ''} "
                                          f"{', '.join(map(repr, unknown))} (parameters: {known})"))
    return faults


def _values_of(values) -> np.ndarray | list:
    return values.values() if isinstance(values, ParameterRange) else values


def _name_faults(name: str) -> list[Fault]:
    where = f"parameters.{name}"
    if name.startswith("_") or name.endswith("__"):
        return [Fault(where, "dunder and underscore names are not allowed")]
    if not _PARAMETER_NAME.fullmatch(name):
        return [Fault(where, "must be a name: a letter, then letters, digits or _ (at most 50)")]
    if name in RESERVED_NAMES or _GRID_NAME.fullmatch(name):
        what = "the identity" if name == IDENTITY else "a name of the dataset"
        return [Fault(where, f"{name!r} is reserved ({what}); choose another name")]
    return []


def _compile_slot(value) -> _Slot:
    if isinstance(value, float):
        return _Slot(constant=np.array([[value]]))
    if isinstance(value, str):
        try:
            return _Slot(whole=parse(value))
        except ExpressionError as error:
            raise _Faults([Fault("", str(error))]) from None
    rows, faults = [], []
    for i, row in enumerate(value):
        compiled = []
        for j, item in enumerate(row):
            if isinstance(item, float):
                compiled.append(item)
                continue
            try:
                expression = parse(item)
            except ExpressionError as error:
                faults.append(Fault(f"[{i}][{j}]", str(error)))
                continue
            if expression.is_matrix:
                faults.append(Fault(f"[{i}][{j}]", "an entry must be a number, not a matrix (I may "
                                                   "only stand for a whole matrix, as in \"w * I\")"))
            compiled.append(expression)
        rows.append(compiled)
    if faults:
        raise _Faults(faults)
    if all(isinstance(item, float) for row in rows for item in row):
        try:
            return _Slot(constant=np.array(rows, dtype=float))
        except ValueError:
            pass  # ragged: Plant refuses it with its own message
    return _Slot(entries=rows)


def _expressions(matrix: str, slot: _Slot):
    if slot.whole is not None:
        yield matrix, slot.whole
    for i, row in enumerate(slot.entries or []):
        for j, item in enumerate(row):
            if isinstance(item, Expression):
                yield f"{matrix}[{i}][{j}]", item


def _size_identities(slots: dict[str, _Slot]) -> list[Fault]:
    """Give each whole-matrix use of I its size, inferred from the other matrices."""
    sizes: dict[str, int] = {}
    for matrix, slot in slots.items():
        rows, cols = _SLOT_DIMS[matrix]
        if slot.whole is not None and slot.whole.is_matrix:
            continue
        if slot.whole is not None:
            shape = (1, 1)  # a number-valued expression is a 1x1 matrix
        elif slot.constant is not None:
            shape = slot.constant.shape
        else:
            shape = (len(slot.entries), len(slot.entries[0]))
        sizes.setdefault(rows, shape[0])
        sizes.setdefault(cols, shape[1])
    identities = [matrix for matrix, slot in slots.items() if slot.whole is not None and slot.whole.is_matrix]
    # I in B or C makes m = n or p = n: sizes flow through them until nothing changes
    changed = True
    while changed:
        changed = False
        for matrix in identities:
            rows, cols = _SLOT_DIMS[matrix]
            for known, unknown in ((rows, cols), (cols, rows)):
                if known in sizes and unknown not in sizes:
                    sizes[unknown] = sizes[known]
                    changed = True
    faults = []
    for matrix in identities:
        slot = slots[matrix]
        rows, cols = _SLOT_DIMS[matrix]
        known = {sizes[d] for d in (rows, cols) if d in sizes}
        if len(known) > 1:
            faults.append(Fault(matrix, f"I needs a square matrix here, but {matrix} must be "
                                        f"{sizes[rows]} x {sizes[cols]}"))
        elif not known:
            unsized = [name for name in identities if not {*_SLOT_DIMS[name]} & sizes.keys()]
            if matrix == unsized[0]:  # one fault for all of them
                faults.append(Fault(matrix, f"the size of I cannot be inferred (I stands for all of "
                                            f"{', '.join(unsized)}); write one of them as a list of rows"))
        else:
            slot.size = known.pop()
    return faults


def _evaluate_slot(slot: _Slot, point: Mapping[str, float], matrix: str) -> np.ndarray:
    if slot.constant is not None:
        return slot.constant
    try:
        if slot.whole is not None:
            value = slot.whole.evaluate(point)
            if isinstance(value, Identity):
                return value.coefficient * np.eye(slot.size)
            return np.array([[value]])
    except ExpressionError as error:
        raise _Faults([Fault(matrix, str(error))]) from None
    faults, rows = [], []
    for i, row in enumerate(slot.entries):
        values = []
        for j, item in enumerate(row):
            if isinstance(item, Expression):
                try:
                    item = item.evaluate(point)
                except ExpressionError as error:
                    faults.append(Fault(f"{matrix}[{i}][{j}]", str(error)))
                    item = math.nan
            values.append(item)
        rows.append(values)
    if faults:
        raise _Faults(faults)
    try:
        return np.array(rows, dtype=float)
    except ValueError:
        return rows  # ragged: Plant refuses it


def _entry_kind(value: Any) -> str:
    # called on the document when validating and on the models when serializing
    if isinstance(value, SystemTemplate):
        return "template"
    return "template" if isinstance(value, Mapping) and "parameters" in value else "system"


SystemEntry = Annotated[
    Union[Annotated[SystemSpec, Tag("system")], Annotated[SystemTemplate, Tag("template")]],
    Discriminator(_entry_kind),
]


@dataclass(frozen=True)
class System:
    """One system of a sweep, as it runs: hand-written, or one point of a template.

    Attributes
    ----------
    label : str
        The ``system`` coordinate's label.
    plant : workers.model.Plant
    parameters : dict
        Parameter name to value; empty for a hand-written system.
    entry : int
        Its place in the file's ``systems`` list.
    loss : float
        Its drop probability, in [0, 1).
    """

    label: str
    plant: Plant
    parameters: dict = field(default_factory=dict)
    entry: int = 0
    loss: float = 0.0

    @property
    def dims(self) -> tuple[int, int, int]:
        """(n, m, p): state, input and output dimensions."""
        return self.plant.n, self.plant.m, self.plant.p


class ValueIterationSpec(_Section):
    """Settings of ``workers.value_iteration.solve``; null means the solver chooses.

    Whether the grid these settings ask for fits the solver's memory is checked with the
    systems and thetas (``limits.value_iteration_faults``).
    """

    points_per_dim: int | None = Field(default=None, le=1_000_001)
    half_width: float | None = None
    tol: float = 1e-9
    max_iter: int = Field(default=10_000, ge=1, le=1_000_000)
    stored_points_per_dim: int | None = Field(default=None, le=10_001)

    @field_validator("points_per_dim", "stored_points_per_dim")
    @classmethod
    def _odd_grid(cls, value: int | None) -> int | None:
        # the solver's rule: odd so that e = 0 is a node, and enough nodes for its spline
        if value is not None and (value < 5 or value % 2 == 0):
            raise ValueError(f"must be an odd integer >= 5 (so that e = 0 is a node), got {value}")
        return value

    @field_validator("half_width", "tol")
    @classmethod
    def _positive(cls, value: float | None) -> float | None:
        return None if value is None else _positive_finite(value)

    @field_validator("tol")
    @classmethod
    def _closable(cls, value: float) -> float:
        if value < MIN_TOL:
            raise ValueError(f"must be >= {MIN_TOL:g}: rounding keeps the bracket J_high - J_low "
                             f"from closing below that, got {value!r}")
        return value


def _unique_policies(policies: list[str] | None) -> list[str] | None:
    faults = [
        Fault(f"[{index}]", f"duplicate policy {policy!r}")
        for index, policy in enumerate(policies or ())
        if policy in policies[:index]
    ]
    if faults:
        raise _Faults(faults)
    return policies


class MonteCarloSpec(_Section):
    """Which policies to evaluate, and how much simulation to spend on each.

    ``estimator`` says how the stored cost of each law is estimated
    (``workers.monte_carlo.best``): ``"renewal"``, unbiased, with renewal cycles of
    1.25 x trials x horizon steps per law; or ``"runs_from_zero"``, the paper's
    protocol of ``trials`` runs of ``horizon`` steps from e = 0, with its +-1 std band
    over trials.
    """

    policies: list[Literal[LAWS]] = Field(default=list(POLICIES), min_length=1)
    trials: StrictInt = Field(default=2000, ge=1)
    horizon: StrictInt = Field(default=1000, ge=1)
    # points per search curve: the store lays out K of them per cell and law (its k
    # coordinate alone was 8 TB at K = 1e12)
    parameters: StrictInt = Field(default=100, ge=1, le=MAX_CURVE_POINTS)
    seed: StrictInt = Field(default=0, ge=0)
    estimator: Literal[ESTIMATORS] = "renewal"

    _unique = field_validator("policies")(_unique_policies)


class ClosedLoopSpec(_Section):
    """The closed-loop check: whole-plant simulations per cell and policy."""

    trials: StrictInt = Field(default=200, ge=1)
    horizon: StrictInt = Field(default=2000, ge=1)


MAX_CHANNEL_POINTS = 1_000
"""Budgets, and slot counts, one channel may list: each budget is a root find over fresh
solves of every loop, each slot count a joint simulation of every scheduler."""

CHANNEL_TRIALS, CHANNEL_HORIZON = 200, 5000
"""The joint simulation of the schedulers when the file leaves ``trials`` or ``horizon`` null."""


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


class ChannelSpec(_Section):
    """One channel shared by every system of the sweep (docs/model.md section 9).

    ``budgets`` are average transmissions a step over all loops, ``slots`` the slot
    counts m (at most m loops send each step); both strictly increasing. ``policies``
    are the schedulers to simulate (null: all three), ``trials`` runs of ``horizon``
    steps per slot count, with common random numbers from ``seed`` (null: the sweep's
    ``monte_carlo.seed``). What a null chose is recorded in the resolved settings.
    """

    budgets: Annotated[list[StrictFloat], Field(min_length=1, max_length=MAX_CHANNEL_POINTS),
                       AfterValidator(_positive_budgets)]
    slots: Annotated[list[Annotated[StrictInt, Field(ge=1)]],
                     Field(min_length=1, max_length=MAX_CHANNEL_POINTS), AfterValidator(_strictly_increasing)]
    policies: list[Literal[SCHEDULERS]] | None = Field(default=None, min_length=1)
    trials: StrictInt | None = Field(default=None, ge=1)
    horizon: StrictInt | None = Field(default=None, ge=1)
    seed: StrictInt | None = Field(default=None, ge=0)
    # left out when false, so that the files of stores laid out before it still match theirs
    joint: StrictBool = Field(default=False, exclude_if=lambda joint: not joint)

    _unique = field_validator("policies")(_unique_policies)

    def resolved(self, seed: int) -> Channel:
        """The channel as the tasks run it, nulls chosen (``seed``: the sweep's)."""
        return Channel(
            budgets=tuple(self.budgets), slots=tuple(self.slots),
            policies=tuple(SCHEDULERS if self.policies is None else self.policies),
            trials=CHANNEL_TRIALS if self.trials is None else self.trials,
            horizon=CHANNEL_HORIZON if self.horizon is None else self.horizon,
            seed=seed if self.seed is None else self.seed, joint=self.joint,
        )


def _channel_faults(channel: Any, systems: list, delay: Any) -> list[Fault]:
    """A channel over fewer than two loops is refused: one loop's budget answer is its own
    rate curve, and its schedulers have no one to share with. The joint optimum of one
    slot (docs/model.md section 12) is refused at ``channel.joint`` unless the sweep has
    exactly two systems, slots holds 1, and the joint solver takes the pair
    (``workers.joint.joint_refusal``: at most 4 joint states, the grid within memory)."""
    if channel is None:
        return []
    if len(systems) < 2:
        return [Fault("channel", f"is shared by the sweep's loops and needs at least 2 systems, "
                                 f"this sweep has {len(systems)}")]
    if not isinstance(channel, Mapping) or channel.get("joint") is not True:
        return []
    if len(systems) != 2:
        return [Fault("channel.joint", f"the exact joint optimum is of two loops on one slot and needs "
                                       f"exactly 2 systems, this sweep has {len(systems)}")]
    slots = channel.get("slots")
    if isinstance(slots, list) and 1 not in slots:
        return [Fault("channel.joint", f"the exact joint optimum is of one slot: slots must hold 1, "
                                       f"got {slots!r}")]
    from workers.joint import joint_refusal

    sizes = [system.dims[0] for system in systems]
    if sum(sizes) > 4:
        return [Fault("channel.joint", f"the two systems have {sizes[0]} + {sizes[1]} = {sum(sizes)} states; the "
                                       f"joint solver supports at most 4 (docs/model.md section 12)")]
    try:
        problems = [Problem(derive(system.plant), 1.0, delay if delay in DELAYS else "one-step", system.loss)
                    for system in systems]
        refusal = joint_refusal(problems)
    except Exception as error:  # noqa: BLE001 - the systems' own faults are reported at their places
        return [Fault("channel.joint", f"the joint solver cannot take these two systems: {error}")]
    return [] if refusal is None else [Fault("channel.joint", refusal)]


_ENTRY = TypeAdapter(SystemEntry)


class SweepSpec(_Section):
    """The sweep file of docs/sweep-file.md, validated.

    Building one (``SweepSpec.model_validate`` or ``load_spec``) checks every rule:
    each system passes ``Plant``, labels are unique, theta values are finite, > 0 and
    strictly increasing, policies are known and unique. Systems may differ in n, m and p
    (the dataset pads the smaller ones: ``storage.dataset``).
    Templates are expanded (after their systems are counted against the limit) and every
    expanded system passes the same rules. ``load_spec`` turns a refusal into a
    ``SpecError`` listing all faults.

    ``entries`` holds the file's ``systems`` as written (hand-written systems and
    templates; ``model_dump`` gives them back under ``systems``); ``systems`` lists every
    system the sweep runs, templates expanded.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, serialize_by_alias=True)

    name: Text | None = Field(default=None, max_length=200)
    # what the plant is, where its numbers come from and why the weights and noise are
    # what they are: an example file says it in itself, since JSON has no comments
    description: str | None = Field(default=None, max_length=4000)
    entries: list[SystemEntry] = Field(alias="systems", min_length=1)
    # exactly one of the two (``_axis_faults``); the one not given is left out of the document
    theta: Theta | None = Field(default=None, exclude_if=lambda theta: theta is None)
    rate: Rate | None = Field(default=None, exclude_if=lambda rate: rate is None)
    delay: Literal[DELAYS] = "one-step"
    value_iteration: ValueIterationSpec = Field(default_factory=ValueIterationSpec)
    monte_carlo: MonteCarloSpec = Field(default_factory=MonteCarloSpec)
    closed_loop: ClosedLoopSpec | None = None
    # left out when absent, so that the files of stores laid out before it still match theirs
    channel: ChannelSpec | None = Field(default=None, exclude_if=lambda channel: channel is None)

    _systems: list = PrivateAttr(default_factory=list)

    @model_validator(mode="wrap")
    @classmethod
    def _check_across_systems(cls, data: Any, handler, info: ValidationInfo) -> SweepSpec:
        # Wrapping lets the rules that span systems run even when some field elsewhere
        # is wrong, so that one refusal lists every fault.
        if isinstance(data, SweepSpec):
            return data
        try:
            spec, faults = handler(data), []
        except ValidationError as error:
            spec, faults = None, _faults_from(error)
        faults.extend(_axis_faults(data))
        raw_systems = data.get("systems") if isinstance(data, Mapping) else None
        systems = []
        if isinstance(raw_systems, list):
            if spec is not None:
                valid = list(enumerate(spec.entries))
            else:
                valid = []
                for index, raw in enumerate(raw_systems):
                    try:
                        valid.append((index, _ENTRY.validate_python(raw)))
                    except ValidationError:
                        pass  # already reported by the handler
            maximum = (info.context or {}).get("max_systems")
            check_expansion([(index, entry.count if isinstance(entry, SystemTemplate) else 1)
                             for index, entry in valid], maximum)
            systems, expansion_faults = _expand(valid)
            faults.extend(expansion_faults)
            validated = {index for index, _ in valid}
            faults.extend(_label_faults(
                [(system.label, system.entry, bool(system.parameters)) for system in systems]
                + [(raw.get("label"), index, False) for index, raw in enumerate(raw_systems)
                   if index not in validated and isinstance(raw, Mapping)]))
            if len(valid) == len(raw_systems) and not expansion_faults:
                faults.extend(_channel_faults(data.get("channel"), systems, data.get("delay", "one-step")))
        if not faults and spec is not None:
            faults = value_iteration_faults(spec, systems)
        if faults:
            raise _Faults(faults) from None
        spec._systems = systems
        return spec

    @property
    def systems(self) -> list[System]:
        """Every system of the sweep, templates expanded, in file order."""
        return self._systems

    def __eq__(self, other: object) -> bool:
        # the fields determine the expanded systems, whose arrays compare ambiguously
        if not isinstance(other, SweepSpec):
            return NotImplemented
        return self.__dict__ == other.__dict__

    @property
    def labels(self) -> list[str]:
        """The system labels, in file order (templates expanded)."""
        return [system.label for system in self.systems]

    @property
    def axis(self) -> str:
        """The cell dim: "theta", or "rate" in a sweep by rate."""
        return "theta" if self.rate is None else "rate"

    @property
    def thetas(self) -> np.ndarray:
        """The values along the cell dim, shape (num,), strictly increasing: the theta
        values, or in a sweep by rate the target rates."""
        values = self.theta if self.rate is None else self.rate
        if isinstance(values, ThetaRange):
            return values.values()
        return np.asarray(values, dtype=float)

    @property
    def sizes(self) -> list[tuple[int, int, int]]:
        """Each system's (n, m, p), in file order (templates expanded)."""
        return [system.dims for system in self.systems]

    def plants(self) -> list[Plant]:
        """The validated ``Plant`` of each system, in file order."""
        return [system.plant for system in self.systems]

    @property
    def parameter_names(self) -> list[str]:
        """The templates' parameter names, in order of first appearance."""
        names: dict[str, None] = {}
        for entry in self.entries:
            if isinstance(entry, SystemTemplate):
                names.update(dict.fromkeys(entry.parameters))
        return list(names)

    def parameter_values(self) -> dict[str, np.ndarray]:
        """Each parameter's value per system, shape (systems,); NaN where a system has none
        (a hand-written system, or a template without that parameter)."""
        return {
            name: np.array([system.parameters.get(name, math.nan) for system in self.systems])
            for name in self.parameter_names
        }

    def settings(self, *, retries: int = 1) -> Settings:
        """The settings this sweep runs with, derived once, defaults filled in.

        Parameters
        ----------
        retries : int
            Retries of a cell that raises (the run's option, kept with the settings the
            tasks receive).
        """
        vi, mc, cl = self.value_iteration, self.monte_carlo, self.closed_loop
        return Settings(
            name=self.name or "sweep", labels=tuple(self.labels), parameter_names=tuple(self.parameter_names),
            losses=tuple(float(system.loss) for system in self.systems),
            thetas=tuple(float(theta) for theta in self.thetas), sizes=tuple(self.sizes), delay=self.delay,
            points_per_dim=vi.points_per_dim, half_width=vi.half_width, tol=vi.tol, max_iter=vi.max_iter,
            requested_stored_points=vi.stored_points_per_dim,
            policies=tuple(mc.policies), trials=mc.trials, horizon=mc.horizon, parameters=mc.parameters,
            seed=mc.seed, estimator=mc.estimator,
            closed_loop_trials=None if cl is None else cl.trials,
            closed_loop_horizon=None if cl is None else cl.horizon,
            retries=retries, channel=None if self.channel is None else self.channel.resolved(mc.seed),
            by_rate=self.rate is not None,
        )

    def resolved(self) -> dict[str, Any]:
        """The settings this sweep runs with as JSON: ``settings().resolved()``."""
        return self.settings().resolved()


def _expand(entries: list[tuple[int, Any]]) -> tuple[list[System], list[Fault]]:
    """Every system of the validated entries, and the faults of the expanded ones.

    An expanded system is validated as a hand-written one (``Plant``, then ``derive``).
    A fault that recurs at several grid points of a template is reported once, at its
    first point, with the number of the others.
    """
    systems, faults = [], []
    for index, entry in entries:
        if isinstance(entry, SystemSpec):
            systems.append(System(entry.label, entry.plant, {}, index, entry.loss))
            continue
        first: dict[tuple[str, str], tuple[Fault, int]] = {}
        for point in entry.points():
            label = entry.label_at(point)
            try:
                plant = Plant(**entry.matrices_at(point))
                loss = entry.loss_at(point)
                _check_critical(derive(plant), loss)
            except _Faults as error:  # an expression that cannot be evaluated here, or the loss
                # grouped by the kind of refusal: the critical loss's numbers differ by point
                point_faults = [(fault, "critical" if "critical" in fault.reason else fault.reason)
                                for fault in error.faults]
            except PlantError as error:
                # grouped by the kind of refusal: its numbers differ from point to point
                point_faults = [(Fault(error.matrix, error.reason), type(error).__name__)]
            else:
                systems.append(System(label, plant, point, index, loss))
                continue
            for fault, kind in point_faults:
                key = (fault.location, kind)
                if key in first:
                    first[key] = (first[key][0], first[key][1] + 1)
                else:
                    at = ", ".join(f"{name}={_format(value)}" for name, value in point.items())
                    first[key] = (Fault(_join(f"systems[{index}]", fault.location),
                                        f"template {entry.label!r} at {at or 'its only point'}: "
                                        f"{fault.reason}"), 0)
        for fault, more in first.values():
            if more:
                fault = Fault(fault.location, f"{fault.reason} (and at {more} more of its "
                                              f"{entry.count} parameter points)")
            faults.append(fault)
    return systems, faults


def _label_faults(labels: list[tuple[Any, int, bool]]) -> list[Fault]:
    """Duplicates among (label, place in the file, from a template) triples."""
    faults, first_seen = [], {}
    for label, index, expanded in sorted(labels, key=lambda item: item[1]):
        if not isinstance(label, str):
            continue
        if label in first_seen:
            origin = f" (from the template at systems[{index}])" if expanded else ""
            faults.append(Fault(
                f"systems[{index}].label",
                f"duplicate label {label!r}{origin} (already used by systems[{first_seen[label]}])",
            ))
        else:
            first_seen[label] = index
    return faults


def load_spec(source: Any, *, limits=None) -> SweepSpec:
    """Read and validate a sweep file.

    Parameters
    ----------
    source : str, os.PathLike, bytes, Mapping or SweepSpec
        A path to a JSON file, JSON text (a str starting with ``{``), bytes of JSON,
        or the parsed document.
    limits : service.config.Limits, optional
        When given, the file's size and the sweep's estimate are checked against it.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SpecError
        Listing every fault with its place (``systems[1].W: not symmetric``).
    LimitError
        If ``limits`` is given and the sweep exceeds one.
    """
    if isinstance(source, (SweepSpec, Mapping)):
        document: Any = source
    else:
        document = read_document(source, limits=limits)
    context = None if limits is None else {"max_systems": limits.max_systems}
    try:
        spec = SweepSpec.model_validate(document, context=context)
    except ValidationError as error:
        for item in error.errors():
            raised = item.get("ctx", {}).get("error")
            if isinstance(raised, _LimitFaults):
                raise LimitError(raised.faults, raised.estimate) from None
        raise SpecError(_faults_from(error)) from None
    if limits is not None:
        check_limits(spec, limits)
    return spec


MAX_NESTING = 32
"""Arrays and objects a sweep file may nest in one another. A valid file nests at most
five deep (``systems[0].A[0][0]``); the bound keeps a deeper one from exhausting the
parser's stack (Python's recursion limit, near 1000)."""

MAX_NUMBER_LENGTH = 100
"""Characters of one number as written. A float has 17 significant digits; the bound
keeps an integer of thousands of digits from costing quadratic time to read (Python
refuses those past 4300 digits)."""

_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"?', re.DOTALL)
"""A JSON string as the parser reads one (an unclosed one runs to the end)."""

_SURROGATE = re.compile("[\ud800-\udfff]")
_SURROGATE_IN_TEXT = re.compile(r"[\ud800-\udfff]|\\u[dD][89a-fA-F]")
"""A surrogate in JSON text: a byte kept, a str's own, or a \\u escape of one."""


class _Refused(NamedTuple):
    """Stands in the parsed document for a value that is refused, until it is located."""

    reason: str


def read_document(source: Any, *, limits=None) -> Any:
    """The JSON document of a sweep file, read within bounds; not yet validated.

    The bytes must be UTF-8; arrays and objects nest at most ``MAX_NESTING`` deep
    (checked before parsing); a number has at most ``MAX_NUMBER_LENGTH`` characters
    and fits a float; NaN and Infinity (not JSON) and a key given twice in one object
    are refused; a string holds Unicode characters only (no lone surrogate).

    Parameters
    ----------
    source : str, os.PathLike or bytes
        A path to a JSON file, JSON text (a str starting with ``{``) or bytes of JSON.
    limits : service.config.Limits, optional
        When given, the file's size is checked against ``max_body_bytes``.

    Raises
    ------
    SpecError
        Listing every fault with its place (``name: not UTF-8: byte 0xe9 ...``).
    LimitError
        If the file is larger than ``limits.max_body_bytes``.
    """
    raw = _read(source)
    size = len(raw) if isinstance(raw, bytes) else len(raw.encode("utf-8", "surrogatepass"))
    if limits is not None and size > limits.max_body_bytes:
        raise LimitError(
            [Fault("", f"the sweep file has {size} bytes, over the limit of "
                       f"{limits.max_body_bytes} (VOI_SWEEP_MAX_BODY_BYTES)")],
            {"body_bytes": size},
        )
    text, faults = (raw, []) if isinstance(raw, str) else _decoded(raw)
    depth = _depth(text)
    if depth > MAX_NESTING:
        raise SpecError([*faults, Fault("", f"arrays and objects nest {depth} deep, over the "
                                            f"limit of {MAX_NESTING}")])
    hooks = _Hooks()
    try:
        document = hooks.loads(text)
    except json.JSONDecodeError as error:
        raise SpecError([*faults, Fault("", f"not valid JSON: {error}")]) from None
    located = []
    if hooks.refused or _SURROGATE_IN_TEXT.search(text):  # a walk of a large document costs seconds
        located = _located_refusals(document, "", kept_bytes=bool(faults))
    if not isinstance(document, dict):
        kind = {list: "an array", str: "a string", bool: "true or false", type(None): "null"}
        located.append(Fault("", "a sweep file is a JSON object, not "
                                 + kind.get(type(document), "a number")))
    if faults and located:
        faults = []  # the strings that hold the bytes are named instead
    if faults or located:
        raise SpecError([*faults, *located])
    return document


def _decoded(data: bytes) -> tuple[str, list[Fault]]:
    """``data`` as UTF-8 text; bytes that are not UTF-8 kept as lone surrogates, with a
    fault that says where the first one is."""
    try:
        return data.decode("utf-8"), []
    except UnicodeDecodeError as error:
        # parsed anyway, so that the strings holding the bytes are named
        line = data.count(b"\n", 0, error.start) + 1
        column = error.start - (data.rfind(b"\n", 0, error.start) + 1) + 1
        return data.decode("utf-8", errors="surrogateescape"), [Fault(
            "", f"not UTF-8: byte 0x{data[error.start]:02x} at line {line}, column {column}; "
                "a sweep file is UTF-8 text")]


def _depth(text: str) -> int:
    """How deep arrays and objects nest in the JSON ``text`` (exact when it is valid).

    Strings are taken out first, then the brackets are counted at C speed: a bracket
    within a string does not nest.
    """
    brackets = np.frombuffer(_STRING.sub("", text).encode("utf-8", "surrogatepass"), np.uint8)
    steps = ((brackets == ord("[")).astype(np.int64) + (brackets == ord("{"))
             - (brackets == ord("]")) - (brackets == ord("}")))
    return int(np.cumsum(steps).max(initial=0))


class _Hooks:
    """``json.loads``'s hooks: each value it refuses stands as a ``_Refused`` in the
    document, to be located; ``refused`` says whether there is one to look for."""

    def __init__(self):
        self.refused = False

    def loads(self, text: str) -> Any:
        return json.loads(text, parse_int=self.integer, parse_float=self.float,
                          parse_constant=self.constant, object_pairs_hook=self.object)

    def refuse(self, reason: str) -> _Refused:
        self.refused = True
        return _Refused(reason)

    def integer(self, literal: str) -> int | _Refused:
        if len(literal) > MAX_NUMBER_LENGTH:
            return self.refuse(f"a number of {len(literal)} characters, over the limit of "
                               f"{MAX_NUMBER_LENGTH}")
        return int(literal)

    def float(self, literal: str) -> float | _Refused:
        if len(literal) > MAX_NUMBER_LENGTH:
            return self.integer(literal)
        value = float(literal)
        if not math.isfinite(value):
            return self.refuse(f"{literal} is beyond the range of a float (about 1.8e308)")
        return value

    def constant(self, literal: str) -> _Refused:
        return self.refuse(f"{literal} is not JSON; write a number")

    def object(self, pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        document = dict(pairs)
        if len(document) < len(pairs):
            keys = [key for key, _ in pairs]
            for key in document:
                if keys.count(key) > 1:
                    document[key] = self.refuse(f"given {keys.count(key)} times in one object")
        return document


def _located_refusals(value: Any, location: str, kept_bytes: bool) -> list[Fault]:
    """Each refused value, and each string that is not Unicode text, with its place.

    ``kept_bytes``: the text holds bytes that are not UTF-8, as U+DC80..U+DCFF.
    """
    if isinstance(value, _Refused):
        return [Fault(location, value.reason)]
    if isinstance(value, str):
        return [Fault(location, _not_text(value, kept_bytes))] if _SURROGATE.search(value) else []
    if isinstance(value, list):
        return [fault for index, item in enumerate(value)
                for fault in _located_refusals(item, _join(location, f"[{index}]"), kept_bytes)]
    if isinstance(value, dict):
        faults = []
        for key, item in value.items():
            place = _join(location, _SURROGATE.sub(lambda found: _escaped(found.group(), kept_bytes), key))
            if _SURROGATE.search(key):
                faults.append(Fault(place, f"key {_not_text(key, kept_bytes)}"))
            faults.extend(_located_refusals(item, place, kept_bytes))
        return faults
    return []


def _kept_byte(character: str, kept_bytes: bool) -> int | None:
    """The byte that surrogateescape kept as ``character``, if it is one."""
    code = ord(character)
    return code - 0xDC00 if kept_bytes and 0xDC80 <= code <= 0xDCFF else None


def _escaped(character: str, kept_bytes: bool) -> str:
    byte = _kept_byte(character, kept_bytes)
    return f"\\u{ord(character):04x}" if byte is None else f"\\x{byte:02x}"


def _not_text(text: str, kept_bytes: bool) -> str:
    character = _SURROGATE.search(text).group()
    byte = _kept_byte(character, kept_bytes)
    if byte is None:
        return f"not Unicode text: \\u{ord(character):04x} is half of a UTF-16 surrogate pair"
    return f"not UTF-8: byte 0x{byte:02x}; a sweep file is UTF-8 text"


def _read(source: Any) -> bytes | str:
    if isinstance(source, bytes) or isinstance(source, str) and source.lstrip().startswith("{"):
        return source
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        try:
            return path.read_bytes()
        except OSError as error:
            raise SpecError([Fault("", f"cannot read {str(path)!r}: {error.strerror}")]) from None
    raise SpecError([Fault("", f"expected a path, JSON text or a mapping, "
                               f"got {type(source).__name__}")])
