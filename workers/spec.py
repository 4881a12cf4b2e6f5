"""The sweep file of SPEC.md ("The sweep file"): its model, its rules and its limits.

``load_spec`` turns a path, a mapping or JSON text into a ``SweepSpec`` or raises one
``SpecError`` that lists every fault, each named by its place in the document
(``systems[1].W: not symmetric``). ``check_limits`` refuses a valid sweep whose
estimated work or memory exceeds the configured ``Limits``, quoting the estimate.

Everything here is checked before anything is scheduled; the numerics never see an
invalid sweep.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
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
    StrictFloat,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from workers.errors import WorkersError
from workers.model import DELAYS, Plant, PlantError, derive

__all__ = [
    "POLICIES",
    "Fault",
    "SpecError",
    "LimitError",
    "SystemSpec",
    "ThetaRange",
    "ValueIterationSpec",
    "MonteCarloSpec",
    "ClosedLoopSpec",
    "SweepSpec",
    "estimate",
    "check_limits",
    "load_spec",
    "stored_points_per_dim",
]

POLICIES = ("voi", "quadratic", "greedy", "norm_Ae", "norm_e", "periodic")
MATRIX_NAMES = ("A", "B", "C", "W", "V", "Q", "R")

# Without points_per_dim the solver picks each cell's grid, so the store needs a size of
# its own: the largest odd count per axis whose n-dimensional grid stays under this many
# points (odd so that a symmetric box has e = 0 on the grid), and never above the cap.
_STORED_GRID_BUDGET = 4096
_STORED_POINTS_CAP = 101


class Fault(NamedTuple):
    """One reason a sweep file is refused.

    Attributes
    ----------
    location : str
        Where in the document, e.g. ``systems[1].W`` or ``theta[3]``; empty for the
        document as a whole.
    reason : str
        Why, e.g. ``not symmetric``.
    """

    location: str
    reason: str

    def __str__(self) -> str:
        return f"{self.location}: {self.reason}" if self.location else self.reason


class SpecError(WorkersError):
    """A sweep file is refused; ``faults`` lists every reason, in document order."""

    def __init__(self, faults: list[Fault]):
        self.faults = list(faults)
        super().__init__("\n".join(str(fault) for fault in self.faults))


class LimitError(SpecError):
    """A valid sweep exceeds a configured limit; ``estimate`` holds the figures."""

    def __init__(self, faults: list[Fault], estimate: dict[str, Any]):
        super().__init__(faults)
        self.estimate = estimate


class _Faults(ValueError):
    """Carries faults with locations relative to the validator's place through pydantic.

    pydantic keeps the raised exception in the error's ``ctx``, so ``_faults_from``
    can recover the structured faults instead of parsing messages.
    """

    def __init__(self, faults: list[Fault]):
        super().__init__("; ".join(str(fault) for fault in faults))
        self.faults = faults


# Tags of the theta union; pydantic puts them into error locations, users never wrote them.
_THETA_TAGS = ("range", "list")


def _location(loc: tuple[str | int, ...]) -> str:
    parts: list[str] = []
    for index, item in enumerate(loc):
        if index > 0 and loc[index - 1] == "theta" and item in _THETA_TAGS:
            continue
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(f".{item}" if parts else str(item))
    return "".join(parts)


def _join(prefix: str, location: str) -> str:
    if not prefix or not location:
        return prefix or location
    return prefix + location if location.startswith("[") else f"{prefix}.{location}"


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


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SystemSpec(_Section):
    """One plant of the sweep: a label and the matrices of ``workers.model.Plant``.

    The matrices must pass ``Plant`` and ``derive``; a refusal is reported at
    ``systems[i].<matrix>``. Scalars are accepted for 1x1 matrices.
    """

    label: str = Field(min_length=1, max_length=200)
    A: Matrix
    B: Matrix
    C: Matrix
    W: Matrix
    V: Matrix
    Q: Matrix
    R: Matrix

    @model_validator(mode="after")
    def _is_a_plant(self) -> SystemSpec:
        try:
            plant = self.plant
            # derive is cheap and catches Riccati failures that would sink every cell
            derive(plant)
        except PlantError as error:
            raise _Faults([Fault(error.matrix, error.reason)]) from None
        return self

    @property
    def plant(self) -> Plant:
        """The ``Plant`` of these matrices (built anew: a Plant is cheap and immutable,
        and keeping none in the model keeps specs comparable and serializable)."""
        return Plant(**{name: getattr(self, name) for name in MATRIX_NAMES})

    @property
    def dims(self) -> tuple[int, int, int]:
        """(n, m, p): state, input and output dimensions."""
        return len(self.A), len(self.B[0]), len(self.C)


class ThetaRange(_Section):
    """``num`` values from ``start`` to ``stop`` inclusive, evenly spaced or geometric."""

    start: float
    stop: float
    num: int = Field(ge=1, le=10**7)
    spacing: Literal["linear", "log"] = "linear"

    _positive = field_validator("start", "stop")(_positive_finite)

    @model_validator(mode="after")
    def _ordered(self) -> ThetaRange:
        if self.stop < self.start:
            raise _Faults([Fault("stop", f"must be >= start ({self.start!r}), got {self.stop!r}")])
        if self.stop == self.start and self.num > 1:
            raise _Faults([Fault("num", "must be 1 when start == stop (the values would repeat)")])
        return self

    def values(self) -> np.ndarray:
        """The theta values, shape (num,)."""
        if self.num == 1:
            return np.array([self.start])
        if self.spacing == "log":
            return np.geomspace(self.start, self.stop, self.num)
        return np.linspace(self.start, self.stop, self.num)


def _theta_list(values: list[float]) -> list[float]:
    faults = []
    for index, value in enumerate(values):
        if not (math.isfinite(value) and value > 0):
            faults.append(Fault(f"[{index}]", f"must be finite and > 0, got {value!r}"))
        elif index > 0 and math.isfinite(values[index - 1]) and value <= values[index - 1]:
            # the theta coordinate must be a monotonic index for nearest selection
            faults.append(Fault(f"[{index}]", f"must be greater than theta[{index - 1}] "
                                     "(values must be strictly increasing)"))
    if faults:
        raise _Faults(faults)
    return values


def _theta_kind(value: Any) -> str:
    return "list" if isinstance(value, (list, tuple, np.ndarray)) else "range"


ThetaList = Annotated[
    list[StrictFloat],
    BeforeValidator(lambda value: value.tolist() if isinstance(value, np.ndarray) else value),
    Field(min_length=1),
    AfterValidator(_theta_list),
]
Theta = Annotated[
    Union[Annotated[ThetaRange, Tag("range")], Annotated[ThetaList, Tag("list")]],
    Discriminator(_theta_kind),
]


class ValueIterationSpec(_Section):
    """Settings of ``workers.value_iteration.solve``; null means the solver chooses."""

    points_per_dim: int | None = None
    half_width: float | None = None
    tol: float = 1e-9
    max_iter: int = Field(default=10_000, ge=1)

    @field_validator("points_per_dim")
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


class MonteCarloSpec(_Section):
    """Which policies to evaluate, and how much simulation to spend on each."""

    policies: list[Literal[POLICIES]] = Field(default=list(POLICIES), min_length=1)
    trials: int = Field(default=2000, ge=1)
    horizon: int = Field(default=1000, ge=1)
    parameters: int = Field(default=100, ge=1)
    seed: int = Field(default=0, ge=0)

    @field_validator("policies")
    @classmethod
    def _unique(cls, policies: list[str]) -> list[str]:
        faults = [
            Fault(f"[{index}]", f"duplicate policy {policy!r}")
            for index, policy in enumerate(policies)
            if policy in policies[:index]
        ]
        if faults:
            raise _Faults(faults)
        return policies


class ClosedLoopSpec(_Section):
    """The closed-loop check: whole-plant simulations per cell and policy."""

    trials: int = Field(default=200, ge=1)
    horizon: int = Field(default=2000, ge=1)


class SweepSpec(_Section):
    """The sweep file of SPEC.md, validated.

    Building one (``SweepSpec.model_validate`` or ``load_spec``) checks every rule:
    each system passes ``Plant``, labels are unique, all systems share n, m, p, theta
    values are finite, > 0 and strictly increasing, policies are known and unique.
    ``load_spec`` turns a refusal into a ``SpecError`` listing all faults.
    """

    name: str | None = Field(default=None, max_length=200)
    systems: list[SystemSpec] = Field(min_length=1)
    theta: Theta
    delay: Literal[DELAYS] = "one-step"
    value_iteration: ValueIterationSpec = Field(default_factory=ValueIterationSpec)
    monte_carlo: MonteCarloSpec = Field(default_factory=MonteCarloSpec)
    closed_loop: ClosedLoopSpec | None = None

    @model_validator(mode="wrap")
    @classmethod
    def _check_across_systems(cls, data: Any, handler) -> SweepSpec:
        # Wrapping lets the rules that span systems run even when some field elsewhere
        # is wrong, so that one refusal lists every fault.
        if isinstance(data, SweepSpec):
            return data
        try:
            spec, faults = handler(data), []
        except ValidationError as error:
            spec, faults = None, _faults_from(error)
        raw_systems = data.get("systems") if isinstance(data, Mapping) else None
        if isinstance(raw_systems, list):
            if spec is not None:
                valid = list(enumerate(spec.systems))
            else:
                valid = []
                for index, raw in enumerate(raw_systems):
                    try:
                        valid.append((index, SystemSpec.model_validate(raw)))
                    except ValidationError:
                        pass  # already reported by the handler
            faults.extend(_label_faults(raw_systems))
            faults.extend(_dimension_faults(valid))
        if faults:
            raise _Faults(faults) from None
        return spec

    @property
    def labels(self) -> list[str]:
        """The system labels, in file order."""
        return [system.label for system in self.systems]

    @property
    def thetas(self) -> np.ndarray:
        """The theta values, shape (num,), strictly increasing."""
        if isinstance(self.theta, ThetaRange):
            return self.theta.values()
        return np.asarray(self.theta, dtype=float)

    @property
    def dims(self) -> tuple[int, int, int]:
        """(n, m, p), shared by every system."""
        return self.systems[0].dims

    def plants(self) -> list[Plant]:
        """The validated ``Plant`` of each system, in file order."""
        return [system.plant for system in self.systems]

    def resolved(self) -> dict[str, Any]:
        """The settings this sweep runs with, defaults filled in (JSON-compatible).

        ``value_iteration.points_per_dim`` stays null when the solver chooses per cell
        (each cell's choice is in the dataset); ``stored_points_per_dim`` is the length
        of the dataset's g_i axes (see ``stored_points_per_dim``).
        """
        settings = self.model_dump(mode="json", exclude={"systems", "theta"})
        n, m, p = self.dims
        settings.update(
            name=self.name or "sweep",
            labels=self.labels,
            theta=self.thetas.tolist(),
            n=n,
            m=m,
            p=p,
            stored_points_per_dim=stored_points_per_dim(n, self.value_iteration.points_per_dim),
        )
        return settings


def _label_faults(raw_systems: list[Any]) -> list[Fault]:
    faults, first_seen = [], {}
    for index, raw in enumerate(raw_systems):
        label = raw.get("label") if isinstance(raw, Mapping) else None
        if not isinstance(label, str):
            continue
        if label in first_seen:
            faults.append(Fault(
                f"systems[{index}].label",
                f"duplicate label {label!r} (already used by systems[{first_seen[label]}])",
            ))
        else:
            first_seen[label] = index
    return faults


def _dimension_faults(valid: list[tuple[int, SystemSpec]]) -> list[Fault]:
    if not valid:
        return []
    first_index, first = valid[0]
    return [
        Fault(
            f"systems[{index}]",
            f"has (n, m, p) = {system.dims} but systems[{first_index}] has {first.dims}; "
            "all systems must share n, m, p",
        )
        for index, system in valid[1:]
        if system.dims != first.dims
    ]


def stored_points_per_dim(n: int, points_per_dim: int | None) -> int:
    """The length of each g_i axis of the dataset.

    Parameters
    ----------
    n : int
        State dimension.
    points_per_dim : int or None
        The sweep's ``value_iteration.points_per_dim``.

    Returns
    -------
    int
        ``points_per_dim`` when it is set (cells are stored exactly). Otherwise the
        largest odd count (at least 5) whose n-dimensional grid has at most 4096 points,
        capped at 101; cells whose automatic grid differs are resampled onto that many points
        spanning their own box.
    """
    if points_per_dim is not None:
        return points_per_dim
    count = min(_STORED_POINTS_CAP, int(math.floor(_STORED_GRID_BUDGET ** (1 / n) + 1e-9)))
    count -= 1 - count % 2
    return max(count, 5)


def estimate(spec: SweepSpec) -> dict[str, Any]:
    """The work and memory a sweep asks for.

    Returns
    -------
    dict
        ``systems``, ``thetas``, ``cells``, ``policies``; ``steps``: simulated steps,
        systems * thetas * policies * trials * horizon for the Monte Carlo plus the same
        product for the closed loop; ``grid_points_per_cell``: points_per_dim ** n, or
        None when the solver chooses; ``stored_bytes``: size of the dataset's grid
        functions (h, Eh, voi in float64).
    """
    n = spec.dims[0]
    systems, thetas = len(spec.systems), len(spec.thetas)
    policies = len(spec.monte_carlo.policies)
    cells = systems * thetas
    steps = cells * policies * spec.monte_carlo.trials * spec.monte_carlo.horizon
    if spec.closed_loop is not None:
        steps += cells * policies * spec.closed_loop.trials * spec.closed_loop.horizon
    points = spec.value_iteration.points_per_dim
    stored = stored_points_per_dim(n, points)
    return {
        "systems": systems,
        "thetas": thetas,
        "cells": cells,
        "policies": policies,
        "steps": steps,
        "grid_points_per_cell": None if points is None else points**n,
        "stored_bytes": cells * 3 * stored**n * 8,
    }


def check_limits(spec: SweepSpec, limits) -> dict[str, Any]:
    """Refuse a sweep over a limit; return the estimate otherwise.

    Parameters
    ----------
    spec : SweepSpec
    limits : service.config.Limits or any object with its ``max_*`` attributes

    Raises
    ------
    LimitError
        With one fault per exceeded limit, quoting the estimate and the variable
        that sets the limit.
    """
    figures = estimate(spec)
    faults = []
    if figures["systems"] > limits.max_systems:
        faults.append(Fault("systems", f"{figures['systems']} systems exceed the limit of "
                                       f"{limits.max_systems} (VOI_SWEEP_MAX_SYSTEMS)"))
    if figures["thetas"] > limits.max_thetas:
        faults.append(Fault("theta", f"{figures['thetas']} theta values exceed the limit of "
                                     f"{limits.max_thetas} (VOI_SWEEP_MAX_THETAS)"))
    grid = figures["grid_points_per_cell"]
    if grid is not None and grid > limits.max_grid_points:
        faults.append(Fault(
            "value_iteration.points_per_dim",
            f"{spec.value_iteration.points_per_dim}**{spec.dims[0]} = {grid} grid points per "
            f"cell exceed the limit of {limits.max_grid_points} (VOI_SWEEP_MAX_GRID_POINTS)",
        ))
    if figures["steps"] > limits.max_steps:
        faults.append(Fault(
            "monte_carlo",
            f"an estimated {figures['steps']:.3g} simulated steps (systems x thetas x policies "
            f"x trials x horizon, plus the closed loop) exceed the limit of "
            f"{limits.max_steps:.3g} (VOI_SWEEP_MAX_STEPS)",
        ))
    if faults:
        raise LimitError(faults, figures)
    return figures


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
    if isinstance(source, SweepSpec):
        document: Any = source
    elif isinstance(source, Mapping):
        document = source
    else:
        text = _read_text(source)
        if limits is not None and len(text.encode()) > limits.max_body_bytes:
            raise LimitError(
                [Fault("", f"the sweep file has {len(text.encode())} bytes, over the limit of "
                           f"{limits.max_body_bytes} (VOI_SWEEP_MAX_BODY_BYTES)")],
                {"body_bytes": len(text.encode())},
            )
        try:
            document = json.loads(text)
        except json.JSONDecodeError as error:
            raise SpecError([Fault("", f"not valid JSON: {error}")]) from None
    try:
        spec = SweepSpec.model_validate(document)
    except ValidationError as error:
        raise SpecError(_faults_from(error)) from None
    if limits is not None:
        check_limits(spec, limits)
    return spec


def _read_text(source: Any) -> str:
    if isinstance(source, bytes):
        return source.decode("utf-8", errors="replace")
    if isinstance(source, str) and source.lstrip().startswith("{"):
        return source
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        try:
            return path.read_text(encoding="utf-8")
        except OSError as error:
            raise SpecError([Fault("", f"cannot read {str(path)!r}: {error.strerror}")]) from None
    raise SpecError([Fault("", f"expected a path, JSON text or a mapping, "
                               f"got {type(source).__name__}")])
