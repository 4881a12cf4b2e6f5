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
values do not depend on which worker ran it, in which batch, or when. (A block's solves
share a ``Reuse``, the pilot of each warm-started from the last; J is bracketed as without
it, and moves within the solve's ``tol``: tests/test_tiny.py.)
"""
from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass

import numpy as np

from storage.names import (CLOSED_LOOP, CURVES, JOINT_PLANE_HALF_WIDTH, JOINT_PLANE_POINTS, POLICY_RESULTS,
                           RATE_POLICY)
from workers import by_rate
from workers.channel import always_send_regulation, channel_values
from workers.joint import joint_values
from workers.errors import WorkersError
from workers.model import MATRICES, PLANT_MATRICES, Model, Plant, derive
from workers.monte_carlo import BestCosts, Curves, best_costs, closed_loops, curves, task_seed
from workers.monte_carlo.best import RENEWAL_STEPS, law_at_best
from workers.settings import Settings
from workers.stopping import Cancelled, Stopped, Watch, watching
from workers.grid_maps import solve_threads
from workers.value_iteration import Reuse, solve

__all__ = ["SystemResult", "CellOutcome", "ChannelOutcome", "ValueIterationFailed", "system_task", "cells_task",
           "cell_values", "rate_cell_values", "channel_task", "one_thread"]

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
    rate_params: dict | None = None  # a sweep by rate: each family's parameter per target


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


def one_thread(function, *args, **kwargs):
    """``function(*args, **kwargs)`` with each solve's transforms on one thread
    (``workers.grid_maps.SOLVE_THREADS``): how the coordinator runs a task on a Dask
    worker, which holds one core."""
    with solve_threads(1):
        return function(*args, **kwargs)


def system_task(settings: Settings, index: int, plant: Plant, watch: Watch | None = None) -> SystemResult:
    """Derive the model, compute the search curves of every searched policy and the best
    costs of ``Settings.system_policies``.

    With ``watch``, a cancel stops it within a moment (raising ``Cancelled``), and it
    has a cell's time limit (raising ``TimeLimitExceeded``, which fails the system's
    cells with that reason). Something unforeseen is tried again ``settings.retries``
    times, as a cell is; a refusal, a cancel or the time limit is not (it would recur).
    """
    with watching(watch):
        for attempt in range(settings.retries + 1):
            try:
                return _system(settings, index, plant)
            except WorkersError:
                raise
            except Exception:  # noqa: BLE001 - raised again once the retries are spent
                if attempt == settings.retries:
                    raise


def _system(settings: Settings, index: int, plant: Plant) -> SystemResult:
    model = derive(plant)
    if settings.by_rate:
        return _rate_system(settings, index, plant, model)
    search = None
    if settings.searched:
        search = curves(
            settings.problem(model, index), np.asarray(settings.thetas), settings.searched,
            parameters=settings.parameters, seed=task_seed(settings.seed, _CURVES, index),
        )
    costs = None
    if settings.system_policies:
        costs = _best_costs(settings, model, search, index, settings.system_policies)
    return SystemResult(index=index, model=model, curves=search, values=_system_values(settings, plant, model),
                        costs=costs)


def _system_values(settings: Settings, plant: Plant, model: Model) -> dict:
    values = {name: getattr(model, name, None) for name in MATRICES}
    for name in PLANT_MATRICES:
        values[name] = getattr(plant, name)
    values["base"] = model.base_for(settings.delay)
    return values


def _rate_families(settings: Settings) -> tuple:
    """The curves of a sweep by rate: the searched laws', and quadratic's for greedy (the
    quadratic law at the target rate)."""
    wanted = set(settings.searched) | ({"quadratic"} if "greedy" in settings.policies else set())
    return tuple(policy for policy in ("quadratic", "norm_Ae", "norm_e", "periodic") if policy in wanted)


def _rate_system(settings: Settings, index: int, plant: Plant, model: Model) -> SystemResult:
    """A sweep by rate's system task: curves that span the targets and each law's
    parameter at every target (``workers.by_rate``); the costs are the cells'."""
    search = params = None
    families = _rate_families(settings)
    if families:
        problem = settings.problem(model, index)
        seed = task_seed(settings.seed, _CURVES, index)
        steps = RENEWAL_STEPS * settings.trials * settings.horizon
        search = by_rate.rate_curves(problem, settings.thetas, families, parameters=settings.parameters,
                                     steps=steps, seed=seed)
        params = by_rate.params_at_rates(problem, search, settings.thetas, steps=steps, seed=seed)
    return SystemResult(index=index, model=model, curves=search, values=_system_values(settings, plant, model),
                        rate_params=params)


def _best_costs(settings: Settings, model: Model, search, index: int, policies, **cell) -> BestCosts:
    """``best_costs`` of ``policies`` on the system's seed: the same estimates whichever task asks."""
    return best_costs(
        settings.problem(model, index), search, policies=policies, trials=settings.trials,
        horizon=settings.horizon, seed=task_seed(settings.seed, _COSTS, index),
        estimator=settings.estimator, thetas=np.asarray(settings.thetas), **cell,
    )


def cell_values(settings: Settings, system: SystemResult, theta_index: int, solution=None,
                reuse: Reuse | None = None) -> dict:
    """Everything the store holds for one (system, theta) cell.

    ``reuse`` (``workers.value_iteration.Reuse``) carries the system's solver structures
    and the warm start from the block's previous cell.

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
    solution = solution or _solved(problem, settings, reuse)
    # voi_lossless: the law a scheduler that ignores the loss computes (laws.py); without
    # a loss that is the cell's own solution
    lossless = None
    if "voi_lossless" in settings.policies:
        lossless = solution if problem.loss == 0 else _solved(problem.lossless(), settings, reuse)
    base = system.values["base"]
    axes = [np.linspace(-w, w, settings.stored_points(system.index)) for w in solution.half_width]
    h, Eh, voi = solution.on_grid(axes)
    values = {
        "J_opt": solution.J, "J_low": solution.J_low, "J_high": solution.J_high,
        "Psi_opt": base + solution.J, "vi_iterations": solution.iterations,
        "vi_converged": solution.converged, "vi_resolved": solution.resolved,
        "edge_mass": solution.edge_mass,
        "eta_low": solution.eta_low, "eta_high": solution.eta_high,
        "rate_opt": solution.rate, "regulation_opt": solution.regulation,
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


def rate_cell_values(settings: Settings, system: SystemResult, rate_index: int,
                     prices: by_rate.PriceFinder | None = None) -> dict:
    """Everything the store holds for one (system, rate) cell of a sweep by rate.

    theta is the price at which the optimal law's rate meets the target (mixing the laws
    at a jump: ``rate_opt`` and ``regulation_opt`` are the mixture's); the other values of
    the optimal law are its solution's at theta. Each law is evaluated at its parameter
    at the target (``workers.by_rate``), its rate stored as ``law_rate``; voi_lossless
    runs the lossless solution at theta / (1 - loss), as in a sweep by theta, at the
    rate that law gives. ``prices`` carries the warm start from the block's previous cell.
    """
    target = float(settings.thetas[rate_index])
    problem = settings.problem(system.model, system.index)
    prices = prices or by_rate.PriceFinder(problem, settings.solver_options)
    try:
        found = prices.solve(target)
    except (WorkersError, ArithmeticError, np.linalg.LinAlgError, MemoryError) as error:
        raise ValueIterationFailed(f"value iteration: {type(error).__name__}: {error}") from error
    P, K = len(settings.policies), settings.parameters
    policy_fields = {name: np.full(P, np.nan) for name in POLICY_RESULTS}
    curve_fields = {name: np.full((P, K), np.nan) for name in CURVES}
    if found.solutions is None:  # rate 1: every step sends, theta = 0, and so does every law
        regulation = always_send_regulation(problem)
        for name, value in (("cost", regulation), ("cost_std", 0.0), ("cost_se", 0.0), ("rate", 1.0),
                            ("regulation", regulation)):
            policy_fields[name][:] = value
        values = {"theta": 0.0, "J_opt": regulation, "rate_opt": 1.0, "regulation_opt": regulation,
                  "Psi_opt": system.values["base"] + regulation}
        return {**values, **_rate_named(policy_fields)}
    theta = found.theta
    solution = found.solutions[0]
    at = problem.at(theta)
    values = cell_values(dataclasses.replace(settings, thetas=(theta,), by_rate=False, policies=(),
                                             closed_loop_trials=None), system, 0, solution=solution)
    for name in POLICY_RESULTS:
        values.pop(name)  # for no policy: this cell's are below
    values.update({"theta": theta, "rate_opt": float(found.rates[0]),
                   "regulation_opt": float(found.regulations[0])})
    lossless = None
    if "voi_lossless" in settings.policies:
        lossless = solution if at.loss == 0 else _solved(at.lossless(), settings)
    search = None if system.curves is None else by_rate.at_rate(system.curves, system.rate_params, rate_index, theta)
    # greedy is evaluated as quadratic, stored as greedy
    asked = tuple(dict.fromkeys(_evaluated_as(policy) for policy in settings.policies))
    costs = best_costs(at, search, policies=asked, trials=settings.trials, horizon=settings.horizon,
                       seed=task_seed(settings.seed, _COSTS, system.index, rate_index), estimator=settings.estimator,
                       solutions={0: solution}, lossless_solutions=None if lossless is None else {0: lossless})
    for p, policy in enumerate(settings.policies):
        q = costs.index(_evaluated_as(policy))
        for name in POLICY_RESULTS:
            policy_fields[name][p] = getattr(costs, name)[q, 0]
    if system.curves is not None:
        for p, policy in enumerate(settings.policies):
            family = _evaluated_as(policy)
            if family in system.curves.families:
                f = system.curves.index(family)
                rate, regulation = system.curves.rate[f, 0], system.curves.regulation[f, 0]
                curve_fields["curve_param"][p] = system.curves.param[f, 0]
                curve_fields["curve_rate"][p], curve_fields["curve_regulation"][p] = rate, regulation
                curve_fields["curve_cost"][p] = theta * rate + regulation
        values.update(curve_fields)
    values.update(_rate_named(policy_fields))
    if settings.closed_loop_trials:
        laws = [law_at_best(_evaluated_as(policy), search, 0,
                            lossless if policy == "voi_lossless" else solution) for policy in settings.policies]
        loops = closed_loops(at, laws, trials=settings.closed_loop_trials, horizon=settings.closed_loop_horizon,
                             seed=task_seed(settings.seed, _CELL, system.index, rate_index))
        for name, field in (("cl_psi", "psi"), ("cl_psi_se", "psi_se"), ("cl_lqg", "lqg"), ("cl_rate", "rate")):
            values[name] = np.array([getattr(loop, field) for loop in loops])
    return values


def _evaluated_as(policy: str) -> str:
    """The law a sweep by rate evaluates for ``policy``: greedy at a target rate is the
    quadratic law there."""
    return "quadratic" if policy == "greedy" else policy


def _rate_named(policy_fields: dict) -> dict:
    """The policy results of a sweep by rate: ``rate`` is the dim there, so ``law_rate``."""
    (law_rate,) = RATE_POLICY
    return {law_rate if name == "rate" else name: value for name, value in policy_fields.items()}


def _solved(problem, settings: Settings, reuse: Reuse | None = None):
    """``solve(problem)`` with the sweep's solver settings; a failure is the cell's."""
    try:
        return solve(problem, **settings.solver_options, reuse=reuse)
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
    # a sweep by rate: the block's cells, in increasing rate, each warm-started from the last
    prices = by_rate.PriceFinder(settings.problem(system.model, system.index), settings.solver_options) \
        if settings.by_rate else None
    # a sweep by theta: the block's solves share the system's structures, each warm-started
    # from the last (``Reuse``: one system's only, as a block is)
    reuse = None if prices is not None else Reuse()
    for theta_index in theta_indices:
        started = time.perf_counter()
        if prices is not None:
            compute = functools.partial(rate_cell_values, settings, system, theta_index, prices)
        else:
            compute = functools.partial(cell_values, settings, system, theta_index, reuse=reuse)
        try:
            with watching(watch):
                values, error = _attempted(settings, compute)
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


_JOINT_PLANE = np.linspace(-JOINT_PLANE_HALF_WIDTH, JOINT_PLANE_HALF_WIDTH, JOINT_PLANE_POINTS)
# the joint law's plane, joint_s1 and joint_s2: storage.dataset.joint_plane() (not imported
# here: of storage, workers import only its names)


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
        The eight ``channel_*`` variables (and the five ``channel_joint*`` with
        ``joint``: the law and voi_index's ranking on the dataset's plane,
        ``storage.dataset.joint_plane()``), or the error that stopped them (retried as a cell is, in the task).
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
            found.update(joint_values(problems, trials=channel.trials, horizon=channel.horizon, seed=channel.seed,
                                      plane=_JOINT_PLANE, solver_options=settings.solver_options))
        return found

    try:
        with watching(watch):
            values, error = _attempted(settings, values)
    except Cancelled as stopped:
        values, error = None, f"{type(stopped).__name__}: {stopped}"
    return ChannelOutcome(values=values, error=error, seconds=time.perf_counter() - started)
