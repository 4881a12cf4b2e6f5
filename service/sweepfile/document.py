"""The sweep file of docs/sweep-file.md: its document model and its rules.

``load_spec`` turns a path, a mapping or JSON text into a ``SweepSpec`` or raises one
``SpecError`` that lists every fault, each named by its place in the document
(``systems[1].W: not symmetric``); with ``limits`` it also refuses a valid sweep over
them (``service.sweepfile.limits``).

A system of the file is either written out (``SystemSpec``) or a template over named
plant parameters (``SystemTemplate`` of ``service.sweepfile.templates``). A
template expands into one system per point of its parameters' product grid; every
expanded system is validated as a hand-written one would be, and ``SweepSpec.systems``
lists them all, in file order, each labeled ``name[a=1.3,w=0.001]``. A system's
``loss`` is a number or an expression of its template's parameters.

Everything here is checked before anything is scheduled; the numerics never see an
invalid sweep, and never this module: ``SweepSpec.settings`` gives them the sweep as a
frozen ``workers.settings.Settings``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import (
    AfterValidator,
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

from service.sweepfile.faults import Fault, LimitError, SpecError, _Faults, _faults_from, _join, _LimitFaults
from service.sweepfile.fields import (
    Matrix,
    Range,
    Rate,
    Text,
    Theta,
    _check_critical,
    _checked_loss,
    _format,
    _lossless,
    _positive_budgets,
    _positive_finite,
    _Section,
    _strictly_increasing,
    _unique_policies,
)
from service.sweepfile.limits import check_expansion, check_limits, value_iteration_faults
from service.sweepfile.reading import read_document
from service.sweepfile.templates import SystemTemplate
from workers.channel import SCHEDULERS
from workers.model import DELAYS, PLANT_MATRICES, Plant, PlantError, derive
from workers.monte_carlo.best import ESTIMATORS
from workers.monte_carlo.laws import LAWS, POLICIES
from workers.problem import Problem
from workers.settings import Channel, Settings

__all__ = [
    "SystemSpec",
    "System",
    "ValueIterationSpec",
    "MonteCarloSpec",
    "ClosedLoopSpec",
    "ChannelSpec",
    "SweepSpec",
    "load_spec",
    "MAX_CURVE_POINTS",
    "MAX_CHANNEL_POINTS",
    "MIN_TOL",
]


MIN_TOL = 1e-14
"""The smallest ``value_iteration.tol``: J_high - J_low is a difference of sums of the
value function, whose rounding is above this."""


MAX_CURVE_POINTS = 10_000
"""``monte_carlo.parameters`` at most: points per search curve (the default is 100)."""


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


def _entry_kind(value: Any) -> str:
    """A system with parameters, or with an expression (a string) in a matrix, is read as a
    template: one rule for expressions and ``I`` in every system, a template or not.
    Called on the document when validating and on the models when serializing."""
    if isinstance(value, SystemTemplate):
        return "template"
    if not isinstance(value, Mapping):
        return "system"
    return "template" if "parameters" in value or any(
        _holds_text(value.get(matrix)) for matrix in PLANT_MATRICES) else "system"


def _holds_text(value: Any) -> bool:
    if isinstance(value, str):
        return True
    return isinstance(value, list) and any(_holds_text(item) for item in value)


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
        if isinstance(values, Range):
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
                    where = f"template {entry.label!r} at {at}" if at else f"system {entry.label!r}"
                    first[key] = (Fault(_join(f"systems[{index}]", fault.location), f"{where}: {fault.reason}"), 0)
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
