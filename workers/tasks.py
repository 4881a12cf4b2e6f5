"""The units of work of a sweep: what a Dask worker runs (no Dask imports here).

A sweep is a grid of (system, theta) cells. Its work splits into

* one ``system_task`` per system: the derived matrices and the search curves, which do
  not depend on theta (one batch of renewal excursions serves every theta);
* one ``cells_task`` per batch of cells of one system: for each cell, value iteration,
  the time-domain cost of every policy at its best parameter, and the optional closed
  loop;
* for a sweep whose loops share a channel, one ``channel_task`` on every system's
  result: the budget solutions, the bounds and the schedulers (``workers.channel``).

Every random stream comes from the sweep's seed and the cell's coordinates, so a cell's
values do not depend on which worker ran it, in which batch, or when.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from storage.names import CLOSED_LOOP, CURVES, POLICY_RESULTS
from workers.channel import channel_values
from workers.joint import joint_values
from workers.errors import WorkersError
from workers.model import MATRICES, PLANT_MATRICES, Model, Plant, derive
from workers.monte_carlo import BestCosts, Curves, best_costs, closed_loops, curves, task_seed
from workers.monte_carlo.best import law_at_best
from workers.settings import Settings
from workers.stopping import Cancelled, Stopped, Watch, watching
from workers.value_iteration import solve

__all__ = ["SystemResult", "CellOutcome", "ChannelOutcome", "ValueIterationFailed", "system_task", "cells_task",
           "cell_values", "channel_task"]

# Seed coordinates below the sweep's seed: (purpose, system index[, theta index]).
_CURVES = 0
_CELL = 1  # the closed loop
_COSTS = 2  # best_costs, per system: its streams are keyed by law and theta themselves


class ValueIterationFailed(WorkersError):
    """A cell's value iteration refused or failed; the message names the cause.

    A ``WorkersError``: the solve is deterministic, so retrying the cell cannot help.
    """


@dataclass(frozen=True)
class SystemResult:
    """A system's derived model, its search curves, its per-system store values, and the
    best costs of ``Settings.system_policies`` (None when there are none)."""

    index: int
    model: Model
    curves: Curves | None
    values: dict
    costs: BestCosts | None = None


@dataclass(frozen=True)
class CellOutcome:
    """One cell's result: ``values`` for the store (or ``written`` there), or its ``error``."""

    system: int
    theta: int
    values: dict | None = None
    error: str | None = None
    seconds: float = 0.0
    written: bool = False


@dataclass(frozen=True)
class ChannelOutcome:
    """The channel's result: ``values`` for ``ResultStore.write_channel``, or its ``error``."""

    values: dict | None = None
    error: str | None = None
    seconds: float = 0.0


def system_task(settings: Settings, index: int, plant: Plant, watch: Watch | None = None) -> SystemResult:
    """Derive the model, compute the search curves of every searched policy and the best
    costs of ``Settings.system_policies``.

    With ``watch``, a cancel stops it within a moment (raising ``Cancelled``), and it
    has a cell's time limit (raising ``TimeLimitExceeded``, which fails the system's
    cells with that reason).
    """
    with watching(watch):
        return _system(settings, index, plant)


def _system(settings: Settings, index: int, plant: Plant) -> SystemResult:
    model = derive(plant)
    search = None
    if settings.searched:
        search = curves(
            settings.problem(model, index), np.asarray(settings.thetas), settings.searched,
            parameters=settings.parameters, seed=task_seed(settings.seed, _CURVES, index),
        )
    costs = None
    if settings.system_policies:
        costs = _best_costs(settings, model, search, index, settings.system_policies)
    values = {name: getattr(model, name, None) for name in MATRICES}
    for name in PLANT_MATRICES:
        values[name] = getattr(plant, name)
    values["base"] = model.base_for(settings.delay)
    return SystemResult(index=index, model=model, curves=search, values=values, costs=costs)


def _best_costs(settings: Settings, model: Model, search, index: int, policies, **cell) -> BestCosts:
    """``best_costs`` of ``policies`` on the system's seed: the same estimates whichever task asks."""
    return best_costs(
        settings.problem(model, index), search, policies=policies, trials=settings.trials,
        horizon=settings.horizon, seed=task_seed(settings.seed, _COSTS, index),
        estimator=settings.estimator, thetas=np.asarray(settings.thetas), **cell,
    )


def cell_values(settings: Settings, system: SystemResult, theta_index: int) -> dict:
    """Everything the store holds for one (system, theta) cell.

    The cell variables of ``storage.dataset`` without the system and theta dims; the
    curves only when a searched policy is evaluated, the closed loop only when the
    sweep has one (left out, they stay NaN in the store).

    Raises
    ------
    ValueIterationFailed
        When value iteration refuses or fails: the cell has no J*, so it fails (and
        ``retry`` computes it again), rather than being stored without it.
    """
    model = system.model
    problem = settings.problem(model, system.index, theta_index)
    solution = _solved(problem, settings)
    # voi_lossless: the law a scheduler that ignores the loss computes (laws.py); without
    # a loss that is the cell's own solution
    lossless = None
    if "voi_lossless" in settings.policies:
        lossless = solution if problem.loss == 0 else _solved(problem.lossless(), settings)
    base = system.values["base"]
    axes = [np.linspace(-w, w, settings.stored_points(system.index)) for w in solution.half_width]
    h, Eh, voi = solution.on_grid(axes)
    values = {
        "J_opt": solution.J, "J_low": solution.J_low, "J_high": solution.J_high,
        "Psi_opt": base + solution.J, "vi_iterations": solution.iterations,
        "vi_converged": solution.converged, "vi_resolved": solution.resolved,
        "edge_mass": solution.edge_mass,
        "eta_low": solution.eta_low, "eta_high": solution.eta_high,
        "h": h, "Eh": Eh, "voi": voi,
        **{f"grid_e{axis}": values for axis, values in enumerate(axes)},
    }

    P, K = len(settings.policies), settings.parameters
    policy_fields = {name: np.full(P, np.nan) for name in POLICY_RESULTS}
    curve_fields = {name: np.full((P, K), np.nan) for name in CURVES}
    loop_fields = {name: np.full(P, np.nan) for name in CLOSED_LOOP}
    in_cell = tuple(policy for policy in settings.policies if policy not in settings.system_policies)
    costs = [system.costs] if system.costs is not None else []
    if in_cell:
        costs.append(_best_costs(settings, model, system.curves, system.index, in_cell,
                                 solutions={theta_index: solution},
                                 lossless_solutions=None if lossless is None else {theta_index: lossless},
                                 theta_indices=(theta_index,)))
    for found in costs:
        for policy in found.policies:
            p, q = settings.policies.index(policy), found.index(policy)
            for name in POLICY_RESULTS:
                policy_fields[name][p] = getattr(found, name)[q, theta_index]
    for p, policy in enumerate(settings.policies):
        if policy in settings.searched:
            f = system.curves.index(policy)
            for name, source in (("curve_param", "param"), ("curve_cost", "cost"),
                                 ("curve_rate", "rate"), ("curve_regulation", "regulation")):
                curve_fields[name][p] = getattr(system.curves, source)[f, theta_index]
    if settings.closed_loop_trials:
        # One seed per cell, shared by every policy: their differences are sharp.
        laws = [law_at_best(policy, system.curves, theta_index,
                            lossless if policy == "voi_lossless" else solution)
                for policy in settings.policies]
        loops = closed_loops(problem, laws, trials=settings.closed_loop_trials,
                             horizon=settings.closed_loop_horizon,
                             seed=task_seed(settings.seed, _CELL, system.index, theta_index))
        for p, loop in enumerate(loops):
            loop_fields["cl_psi"][p], loop_fields["cl_psi_se"][p] = loop.psi, loop.psi_se
            loop_fields["cl_lqg"][p], loop_fields["cl_rate"][p] = loop.lqg, loop.rate
    values.update(policy_fields)
    # What this sweep does not compute stays out: the store keeps its fill value (NaN)
    # without a chunk write, and a cell of a Zarr store costs about 1 ms per chunk.
    if settings.searched:
        values.update(curve_fields)
    if settings.closed_loop_trials:
        values.update(loop_fields)
    return values


def _solved(problem, settings: Settings):
    """``solve(problem)`` with the sweep's solver settings; a failure is the cell's."""
    try:
        return solve(problem, **settings.solver_options)
    except Stopped:
        raise  # not the solve's failure: the cell's (a time limit) or the sweep's (a cancel)
    except (WorkersError, ArithmeticError, np.linalg.LinAlgError, MemoryError) as error:
        raise ValueIterationFailed(f"value iteration: {type(error).__name__}: {error}") from error


def cells_task(settings: Settings, system: SystemResult, theta_indices, store=None,
               watch: Watch | None = None) -> list[CellOutcome]:
    """Run a batch of cells of one system; a cell that raises is retried, then reported.

    A failing cell does not stop the others of its batch. With ``store`` (a result
    store's ``for_workers()`` handle) the finished cells are written to it here, in the
    worker (each cell owns its chunks, so workers never contend), and the outcomes
    carry no values.

    With ``watch`` (``workers.stopping``), a cell over its time limit fails with that
    reason, and a cancel stops the batch within a moment, between two cells or inside
    one: the cells finished before it are returned (and written), the others not.
    """
    outcomes = []
    for theta_index in theta_indices:
        started = time.perf_counter()
        try:
            with watching(watch):
                values, error = _attempted(settings, lambda: cell_values(settings, system, theta_index))
        except Cancelled:
            break
        outcomes.append(CellOutcome(system.index, theta_index, values=values, error=error,
                                    seconds=time.perf_counter() - started))
        if watch is not None and watch.is_cancelled():
            break
    if store is not None:
        finished = [(o.system, o.theta, o.values) for o in outcomes if o.error is None]
        if finished:
            store.write_cells(finished)
        outcomes = [dataclasses.replace(o, values=None, written=o.error is None) for o in outcomes]
    return outcomes


def _attempted(settings: Settings, compute) -> tuple[dict | None, str | None]:
    """``(compute(), None)``, or ``(None, why it failed)``; retried ``settings.retries``
    times when it raises something unforeseen, never for a refusal that would recur."""
    for _ in range(settings.retries + 1):
        try:
            return compute(), None
        except ValueIterationFailed as error:  # its message names the cause
            return None, str(error)
        except Cancelled:
            raise  # the sweep's: nothing to record here
        except WorkersError as error:  # a refusal of the inputs: retrying cannot help
            return None, f"{type(error).__name__}: {error}"
        except Exception as error:  # noqa: BLE001 - recorded with its work; the sweep goes on
            failure = f"{type(error).__name__}: {error}"
    return None, failure


def channel_task(settings: Settings, *systems: SystemResult | Plant, watch: Watch | None = None) -> ChannelOutcome:
    """The channel the sweep's loops share (docs/model.md section 9): ``workers.channel.channel_values``
    on every system's ``Problem``.

    Parameters
    ----------
    settings : Settings
        With a ``channel``.
    *systems : SystemResult or Plant
        Every system of the sweep, in its order: a system task's result, or, for a
        system whose cells an earlier run finished, its plant (derived here: a
        Riccati equation or two, where its system task would compute its curves again).
    watch : workers.stopping.Watch, optional
        A cancel stops the channel within a moment (its outcome then says so); over the
        time limit, it fails with that reason.

    Returns
    -------
    ChannelOutcome
        The eight ``channel_*`` variables (and the three ``channel_joint*`` with
        ``joint``), or the error that stopped them (retried as a cell is, in the task).
    """
    started = time.perf_counter()
    channel = settings.channel
    problems = [settings.problem(system.model if isinstance(system, SystemResult) else derive(system), index)
                for index, system in enumerate(systems)]

    def values():
        found = channel_values(problems, budgets=channel.budgets, slots=channel.slots, policies=channel.policies,
                               trials=channel.trials, horizon=channel.horizon, seed=channel.seed,
                               solver_options=settings.solver_options)
        if channel.joint:
            found.update(joint_values(problems, trials=channel.trials, horizon=channel.horizon, seed=channel.seed))
        return found

    try:
        with watching(watch):
            values, error = _attempted(settings, values)
    except Cancelled as stopped:
        values, error = None, f"{type(stopped).__name__}: {stopped}"
    return ChannelOutcome(values=values, error=error, seconds=time.perf_counter() - started)
