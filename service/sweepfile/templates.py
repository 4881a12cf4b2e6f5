"""A sweep file's templates: systems over named plant parameters (docs/sweep-file.md).

A ``SystemTemplate`` holds numbers and expressions of ``workers.templates``; it expands
into one system per point of its parameters' product grid, each labeled
``name[a=1.3,w=0.001]``. ``RESERVED_NAMES`` are the names a parameter may not take.
"""
from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Union

import numpy as np
from pydantic import BeforeValidator, Field, PrivateAttr, StrictFloat, field_validator, model_validator

from service.sweepfile.faults import Fault, _Faults, _join
from service.sweepfile.fields import (
    ParameterValues,
    Range,
    Text,
    _checked_loss,
    _format,
    _lossless,
    _rounded,
    _Section,
)
from storage.names import CHANNEL_DIMS, DIMS, LOSS, POINTS, QUERY_NAMES, SIZES, VARIABLES
from workers.model import PLANT_MATRICES
from workers.templates import IDENTITY, Expression, ExpressionError, Identity, parse

__all__ = ["SystemTemplate", "RESERVED_NAMES"]


RESERVED_NAMES = frozenset({IDENTITY, LOSS, *SIZES, POINTS, *DIMS, *CHANNEL_DIMS, *VARIABLES, *QUERY_NAMES})
"""Names a parameter may not take: I, and the dims, coordinates and variables of the
dataset (``storage.names``; a parameter becomes a coordinate of that name), besides g<i>
and grid_e<i>, and the REST data route's own query parameters (``format``). ``loss`` is
a system's field, and a coordinate of that name; ``n_states``, ``n_inputs``, ``n_outputs`` and
``n_points`` are each system's sizes."""

_PARAMETER_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,49}")
_GRID_NAME = re.compile(r"g\d+|grid_e\d+")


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
    Without ``parameters`` it is one system, written with expressions (``"C": "I"``).
    """

    label: Text = Field(min_length=1, max_length=200)
    A: TemplateMatrix
    B: TemplateMatrix
    C: TemplateMatrix
    W: TemplateMatrix
    V: TemplateMatrix
    Q: TemplateMatrix
    R: TemplateMatrix
    parameters: dict[str, ParameterValues] = Field(default_factory=dict, exclude_if=lambda names: not names)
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
        return math.prod(values.num if isinstance(values, Range) else len(values)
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
            known = (f"parameters: {', '.join(parameters)}" if parameters
                     else "a system without parameters knows only I")
            faults.append(Fault(location, f"unknown name{'s' if len(unknown) > 1 else ''} "
                                          f"{', '.join(map(repr, unknown))} ({known})"))
    return faults


def _values_of(values) -> np.ndarray | list:
    """A parameter's values, a range's kept to ``PARAMETER_DIGITS`` significant digits (a
    list's are when it is validated)."""
    if isinstance(values, Range):
        return np.array([_rounded(value) for value in values.values()])
    return values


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
