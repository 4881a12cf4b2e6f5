"""The units of work of a sweep: what a Dask worker runs (no Dask imports here).

A sweep is a grid of (system, theta) cells. Its work splits into

* one ``system_task`` per system: the derived matrices and the search curves, which do
  not depend on theta (one batch of renewal excursions serves every theta);
* one ``cells_task`` per batch of cells of one system: for each cell, value iteration,
  the time-domain cost of every policy at its best parameter, and the optional closed
  loop.

Every random stream comes from the sweep's seed and the cell's coordinates, so a cell's
values do not depend on which worker ran it, in which batch, or when.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from workers.errors import WorkersError
from workers.model import Model, Plant, derive
from workers.monte_carlo import Curves, closed_loop, curves, evaluate, task_seed
from workers.value_iteration import solve

__all__ = ["Settings", "SystemResult", "CellOutcome", "settings_of", "system_task", "cells_task", "cell_values",
           "cell_result", "VALUE_ITERATION_VARIABLES"]

SEARCHED = ("quadratic", "norm_Ae", "norm_e", "periodic")
"""Policies whose parameter comes from a search curve."""

MATRICES = ("A", "B", "C", "W", "V", "Q", "R", "S", "L", "Sigma", "M", "P_prior", "P_post", "K", "Xi")

# Seed coordinates below the sweep's seed: (purpose, system index[, theta index]).
_CURVES = 0
_CELL = 1


@dataclass(frozen=True)
class Settings:
    """What every task of one sweep needs to know, resolved from the sweep file."""

    thetas: tuple
    delay: str
    points_per_dim: int | None
    half_width: float | None
    tol: float
    max_iter: int
    policies: tuple
    trials: int
    horizon: int
    parameters: int
    seed: int
    closed_loop_trials: int | None
    closed_loop_horizon: int | None
    stored_points: int
    retries: int = 1

    @property
    def searched(self) -> tuple:
        return tuple(policy for policy in SEARCHED if policy in self.policies)

    def steps_per_cell(self) -> int:
        """Simulated steps of one cell: a measure of its work."""
        steps = len(self.policies) * self.trials * self.horizon
        if self.closed_loop_trials:
            steps += len(self.policies) * self.closed_loop_trials * self.closed_loop_horizon
        return steps


def settings_of(spec, *, retries: int = 1) -> Settings:
    """The ``Settings`` of a validated ``workers.spec.SweepSpec``."""
    from workers.spec import stored_points_per_dim

    vi, mc, cl = spec.value_iteration, spec.monte_carlo, spec.closed_loop
    return Settings(
        thetas=tuple(float(theta) for theta in spec.thetas), delay=spec.delay,
        points_per_dim=vi.points_per_dim, half_width=vi.half_width, tol=vi.tol,
        max_iter=vi.max_iter, policies=tuple(mc.policies), trials=mc.trials, horizon=mc.horizon,
        parameters=mc.parameters, seed=mc.seed,
        closed_loop_trials=None if cl is None else cl.trials,
        closed_loop_horizon=None if cl is None else cl.horizon,
        stored_points=stored_points_per_dim(spec.dims[0], vi.points_per_dim), retries=retries,
    )


@dataclass(frozen=True)
class SystemResult:
    """A system's derived model, its search curves and its per-system store values."""

    index: int
    model: Model
    curves: Curves | None
    values: dict


@dataclass(frozen=True)
class CellOutcome:
    """One cell's result: ``values`` for the store (or ``written`` there), or its ``error``."""

    system: int
    theta: int
    values: dict | None = None
    error: str | None = None
    seconds: float = 0.0
    written: bool = False
    partial: dict | None = None
    """For a finished cell whose value iteration failed: variable name to error (see
    ``cell_result``); the other variables are stored."""


def system_task(settings: Settings, index: int, plant: Plant) -> SystemResult:
    """Derive the model and compute the search curves of every searched policy."""
    model = derive(plant)
    search = None
    if settings.searched:
        search = curves(
            model, np.asarray(settings.thetas), settings.searched, parameters=settings.parameters,
            seed=task_seed(settings.seed, _CURVES, index), delay=settings.delay,
        )
    values = {name: getattr(model, name, None) for name in MATRICES}
    for name in ("A", "B", "C", "W", "V", "Q", "R"):
        values[name] = getattr(plant, name)
    values["base"] = model.base_for(settings.delay)
    return SystemResult(index=index, model=model, curves=search, values=values)


def _law(policy: str, system: SystemResult, theta_index: int, theta: float, solution):
    """The policy spec of ``workers.monte_carlo`` at its best parameter, and that parameter."""
    if policy == "voi":
        return solution, math.nan
    if policy == "greedy":
        return "greedy", theta
    family = system.curves.index(policy)
    parameter = float(system.curves.best_param[family, theta_index])
    return (policy, int(parameter) if policy == "periodic" else parameter), parameter


def cell_values(settings: Settings, system: SystemResult, theta_index: int) -> dict:
    """Everything the store holds for one (system, theta) cell.

    Returns
    -------
    dict
        Cell variables of ``storage.dataset`` without the system and theta dims; the
        curves only when a searched policy is evaluated, the closed loop only when the
        sweep has one (left out, they stay NaN in the store).
    """
    values, errors = cell_result(settings, system, theta_index)
    return _CellValues(values, errors)


class _CellValues(dict):
    """A cell's values, with ``errors`` (see ``cell_result``) riding along to the outcome."""

    def __init__(self, values: dict, errors: dict):
        super().__init__(values)
        self.errors = errors


VALUE_ITERATION_VARIABLES = ("J_opt", "J_low", "J_high", "Psi_opt", "vi_iterations", "vi_converged",
                             "edge_mass", "eta_low", "eta_high", "h", "Eh", "voi")
"""The cell variables that come from value iteration (with the grid coordinates)."""


def cell_result(settings: Settings, system: SystemResult, theta_index: int) -> tuple[dict, dict]:
    """A cell's store values, and the errors that kept some of them from being computed.

    When value iteration refuses or fails, the threshold laws (which need none of it)
    are still evaluated and returned; the value-iteration variables and the voi law's
    rows stay out (NaN in the store), and each is named in the errors.

    Returns
    -------
    values : dict
        As ``cell_values``.
    errors : dict of str to str
        Variable name (a policy variable as "cost[voi]") to the error's message; empty
        when everything was computed.
    """
    theta = settings.thetas[theta_index]
    model = system.model
    errors = {}
    values = {}
    try:
        solution = solve(
            model, theta, delay=settings.delay, points_per_dim=settings.points_per_dim,
            half_width=settings.half_width, tol=settings.tol, max_iter=settings.max_iter,
        )
    except (WorkersError, ArithmeticError, np.linalg.LinAlgError, MemoryError) as error:
        solution = None
        message = f"value iteration: {type(error).__name__}: {error}"
        for name in VALUE_ITERATION_VARIABLES:
            errors[name] = message
        for axis in range(model.n):
            errors[f"grid_e{axis}"] = message
        if "voi" in settings.policies:
            names = ("cost", "cost_std", "cost_se", "rate", "regulation")
            if settings.closed_loop_trials:
                names += ("cl_psi", "cl_psi_se", "cl_lqg", "cl_rate")
            for name in names:
                errors[f"{name}[voi]"] = message
    if solution is not None:
        base = system.values["base"]
        axes = [np.linspace(-w, w, settings.stored_points) for w in solution.half_width]
        h, Eh, voi = solution.on_grid(axes)
        values.update({
            "J_opt": solution.J, "J_low": solution.J_low, "J_high": solution.J_high,
            "Psi_opt": base + solution.J, "vi_iterations": solution.iterations,
            "vi_converged": solution.converged, "edge_mass": solution.edge_mass,
            "eta_low": solution.eta_low, "eta_high": solution.eta_high,
            "h": h, "Eh": Eh, "voi": voi,
            **{f"grid_e{axis}": values for axis, values in enumerate(axes)},
        })

    # One seed per cell, shared by every policy: their differences are sharp.
    seed = task_seed(settings.seed, _CELL, system.index, theta_index)
    P, K = len(settings.policies), settings.parameters
    policy_fields = {name: np.full(P, np.nan) for name in
                     ("cost", "cost_std", "cost_se", "rate", "regulation", "param")}
    curve_fields = {name: np.full((P, K), np.nan) for name in
                    ("curve_param", "curve_cost", "curve_rate", "curve_regulation")}
    loop_fields = {name: np.full(P, np.nan) for name in ("cl_psi", "cl_psi_se", "cl_lqg", "cl_rate")}
    for p, policy in enumerate(settings.policies):
        if policy == "voi" and solution is None:
            continue
        law, parameter = _law(policy, system, theta_index, theta, solution)
        result = evaluate(model, theta, law, trials=settings.trials, horizon=settings.horizon,
                          seed=seed, delay=settings.delay)
        for name in ("cost", "cost_std", "cost_se", "rate", "regulation"):
            policy_fields[name][p] = getattr(result, name)
        policy_fields["param"][p] = parameter
        if policy in settings.searched:
            f = system.curves.index(policy)
            for name, source in (("curve_param", "param"), ("curve_cost", "cost"),
                                 ("curve_rate", "rate"), ("curve_regulation", "regulation")):
                curve_fields[name][p] = getattr(system.curves, source)[f, theta_index]
        if settings.closed_loop_trials:
            loop = closed_loop(model, theta, law, trials=settings.closed_loop_trials,
                               horizon=settings.closed_loop_horizon, seed=seed, delay=settings.delay)
            loop_fields["cl_psi"][p], loop_fields["cl_psi_se"][p] = loop.psi, loop.psi_se
            loop_fields["cl_lqg"][p], loop_fields["cl_rate"][p] = loop.lqg, loop.rate
    values.update(policy_fields)
    # What this sweep does not compute stays out: the store keeps its fill value (NaN)
    # without a chunk write, and a cell of a Zarr store costs about 1 ms per chunk.
    if settings.searched:
        values.update(curve_fields)
    if settings.closed_loop_trials:
        values.update(loop_fields)
    return values, errors


def cells_task(settings: Settings, system: SystemResult, theta_indices, store=None) -> list[CellOutcome]:
    """Run a batch of cells of one system; a cell that raises is retried, then reported.

    A failing cell does not stop the others of its batch. With ``store`` (a result
    store's ``for_workers()`` handle) the finished cells are written to it here, in the
    worker (each cell owns its chunks, so workers never contend), and the outcomes
    carry no values.
    """
    outcomes = []
    for theta_index in theta_indices:
        started = time.perf_counter()
        for _ in range(settings.retries + 1):
            try:
                values = cell_values(settings, system, theta_index)
                outcome = CellOutcome(system.index, theta_index, values=dict(values),
                                      partial=dict(getattr(values, "errors", None) or {}) or None)
                break
            except WorkersError as error:  # a refusal of the inputs: retrying cannot help
                outcome = CellOutcome(system.index, theta_index, error=f"{type(error).__name__}: {error}")
                break
            except Exception as error:  # noqa: BLE001 - recorded with its cell; the sweep goes on
                outcome = CellOutcome(system.index, theta_index, error=f"{type(error).__name__}: {error}")
        outcomes.append(dataclasses.replace(outcome, seconds=time.perf_counter() - started))
    if store is not None:
        finished = [(o.system, o.theta, o.values) for o in outcomes if o.error is None]
        if finished:
            store.write_cells(finished)
        outcomes = [dataclasses.replace(o, values=None, written=o.error is None) for o in outcomes]
    return outcomes
