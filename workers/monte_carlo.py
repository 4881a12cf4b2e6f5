"""Monte Carlo evaluation of scheduling laws (MODEL.md sections 5 and 6).

Four estimators, each for a question of its own:

``evaluate``
    The paper's protocol: ``trials`` independent runs of ``horizon`` steps of the
    mismatch e from e = 0, for one law at one theta.
``curves``
    The search curves of the threshold families by the renewal estimator: one batch of
    excursions serves every threshold, every theta and every family at once. The
    periodic curve is exact.
``best_costs``
    The time-domain cost of every law at the best parameter its curve found, on random
    numbers independent of the search.
``closed_loop``
    The whole plant (x, the steady Kalman filter, the remote predictor, u = -L xc and
    the scheduler), to check Psi = base + J end to end.

Policies
--------
A policy is given as one of

* ``"greedy"``: send when e'We >= theta, W = ``model.weight(delay)``;
* ``("quadratic", eta)``: send when e'We >= eta;
* ``("norm_Ae", eta)``: send when ||Ae|| >= eta;
* ``("norm_e", eta)``: send when ||e|| >= eta;
* ``("periodic", N)``: send at the steps k with k % N == 0 (N >= 1);
* a value-iteration ``Solution`` (or ``("voi", solution)``): send when
  ``solution.policy(e)`` is True (VoI(e) >= 0; outside its grid it sends);
* any callable ``f(e)`` taking e of shape (B, n) and returning a bool array of shape
  (B,): send where True.

Costs
-----
Every estimate reports the average cost J, the rate (the average of delta) and the
regulation cost, the average of the stage cost's waiting part (1 - delta) e'We. So
J = theta * rate + regulation holds exactly, by construction. (The paper's trade-off
figure writes the regulation measure without the (1 - delta) factor; this module uses
the stage-cost split.)

Speed
-----
Pure numpy, vectorised over trials or excursions, with the states held as columns
(n, B) inside the loops. Compiled kernels (numba) of the same loops measured 2-3x
faster, below the 5x that would justify the dependency; benchmarks/monte_carlo.py
keeps that measurement.

Seeds
-----
Every random function takes ``seed``: an int or a ``numpy.random.SeedSequence``.
Every stream is a child ``SeedSequence(entropy, spawn_key=seed's spawn_key + (purpose,
index))``: one stream per trial for ``evaluate`` and ``closed_loop``, one per block of
``BLOCK`` excursions for ``curves``. So results do not depend on how trials are split
into chunks, and the purposes never share numbers. ``task_seed`` folds a task's
coordinates into a seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from workers.errors import ArgumentError
from workers.model import Model, _check_delay

__all__ = [
    "FAMILIES",
    "POLICIES",
    "BLOCK",
    "Evaluation",
    "Curves",
    "BestCosts",
    "ClosedLoop",
    "task_seed",
    "evaluate",
    "curves",
    "periodic_curve",
    "best_costs",
    "closed_loop",
]

FAMILIES = ("quadratic", "norm_Ae", "norm_e")
"""The threshold families: send when score(e) >= eta."""

POLICIES = ("voi", "quadratic", "greedy", "norm_Ae", "norm_e", "periodic")
"""Every named law of MODEL.md section 5."""

BLOCK = 16384
"""Excursions per random stream in ``curves``; part of what a seed means there."""

# Stream purposes, the first spawn-key entry below the caller's own key.
_TIME_DOMAIN = 1
_RENEWAL = 2
_PILOT = 3
_CLOSED_LOOP = 4
_BEST = 5

_MEMORY_FLOATS = 1 << 22  # noise draws per chunk of trials (32 MB, twice that with their copy)
_PILOT_EXCURSIONS = 8192
_PILOT_POINTS = 600
_PILOT_STOP_COST = 10.0  # pilot excursions stop once waiting has cost this many theta_max
_RANGE_MARGIN = 2.0  # the searched range spans the pilot's optima times/divided by this
_WIDEN = 4.0
_MAX_ROUNDS = 5
_FLAT_LEFT = 1e-4  # below this mean extra cycle length the left end already always sends
_CENSORED_EDGE = 0.01  # an upper edge this censored is as far as the cap allows


# --------------------------------------------------------------------------- seeds


def _root(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ArgumentError(f"seed: must be a non-negative int or a numpy SeedSequence, got {seed!r}")
    return np.random.SeedSequence(int(seed))


def _child(root: np.random.SeedSequence, *key: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(
        root.entropy, spawn_key=tuple(root.spawn_key) + tuple(int(k) for k in key),
        pool_size=root.pool_size,
    )


def _generator(root: np.random.SeedSequence, *key: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(_child(root, *key)))


def task_seed(seed, *coordinates: int) -> np.random.SeedSequence:
    """The seed of one task: ``seed`` with the task's integer coordinates appended.

    Parameters
    ----------
    seed : int or numpy.random.SeedSequence
        The sweep's seed.
    *coordinates : int
        The task's place in the sweep, for example (system index, theta index).

    Returns
    -------
    numpy.random.SeedSequence
        Pass it as ``seed`` to any function here.
    """
    return _child(_root(seed), *coordinates)


def _seed_record(root: np.random.SeedSequence) -> tuple:
    return (root.entropy, tuple(root.spawn_key))


# ------------------------------------------------------------- elementwise algebra
#
# Products are written out column by column instead of with matmul: BLAS may round a
# row differently depending on where it sits in the array, and a trial's numbers must
# not depend on which chunk it was simulated in.


def _matvec(matrix: np.ndarray, e: np.ndarray) -> np.ndarray:
    """(matrix @ e[..., :, None])[..., 0] for e of shape (..., n), row by row exact."""
    out = np.empty(e.shape[:-1] + (matrix.shape[0],))
    for i in range(matrix.shape[0]):
        column = e[..., 0] * matrix[i, 0]
        for j in range(1, e.shape[-1]):
            column += e[..., j] * matrix[i, j]
        out[..., i] = column
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = a[..., 0] * b[..., 0]
    for j in range(1, a.shape[-1]):
        out += a[..., j] * b[..., j]
    return out


def _quadratic(e: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """e'We for e of shape (..., n)."""
    return _dot(e, _matvec(weight, e))


def _norm(e: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(e, e))


def _psd_sqrt(matrix: np.ndarray) -> np.ndarray:
    """F with F F' = matrix for a symmetric positive semidefinite (possibly singular) matrix."""
    eigenvalues, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ vectors.T


def _score(family: str, e: np.ndarray, weight: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The quantity a threshold family compares with eta, for e of shape (..., n)."""
    if family == "quadratic":
        return _quadratic(e, weight)
    if family == "norm_Ae":
        return _norm(_matvec(A, e))
    return _norm(e)


# ----------------------------------------------------------------------- policies


@dataclass(frozen=True)
class _Law:
    """A resolved policy: exactly one of ``family``, ``period`` or ``sends`` is set."""

    name: str
    parameter: float | None = None
    family: str | None = None
    period: int | None = None
    sends: Callable | None = None


def _is_solution(policy) -> bool:
    return callable(getattr(policy, "policy", None)) and hasattr(policy, "J") and hasattr(
        policy, "theta"
    )


def _positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ArgumentError(f"policy: the parameter of {name!r} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise ArgumentError(f"policy: the parameter of {name!r} must be finite and >= 0, got {value!r}")
    return value


def _resolve(policy, theta: float) -> _Law:
    """Turn a policy spec (see the module docstring) into a ``_Law``."""
    if _is_solution(policy):
        return _Law("voi", sends=policy.policy)
    if isinstance(policy, str):
        if policy == "greedy":
            return _Law("greedy", family="quadratic", parameter=theta)
        if policy == "voi":
            raise ArgumentError("policy: 'voi' needs its Solution; pass the Solution itself or ('voi', solution)")
        if policy in FAMILIES or policy == "periodic":
            raise ArgumentError(f"policy: {policy!r} needs a parameter; pass ({policy!r}, value)")
        raise ArgumentError(f"policy: unknown name {policy!r}; expected one of {POLICIES}")
    if isinstance(policy, tuple):
        if len(policy) != 2 or not isinstance(policy[0], str):
            raise ArgumentError(f"policy: a tuple must be (name, parameter), got {policy!r}")
        name, parameter = policy
        if name in FAMILIES:
            return _Law(name, parameter=_positive(name, parameter), family=name)
        if name == "periodic":
            try:
                whole = not isinstance(parameter, (bool, np.bool_)) and int(parameter) == parameter >= 1
            except (TypeError, ValueError, OverflowError):
                whole = False
            if not whole:
                raise ArgumentError(f"policy: the period of 'periodic' must be an integer >= 1, got {parameter!r}")
            return _Law("periodic", parameter=float(int(parameter)), period=int(parameter))
        if name == "greedy":
            if parameter is not None:
                raise ArgumentError("policy: 'greedy' takes no parameter (its threshold is theta)")
            return _Law("greedy", family="quadratic", parameter=theta)
        if name == "voi":
            if not _is_solution(parameter):
                raise ArgumentError("policy: ('voi', x) needs a value-iteration Solution as x")
            return _Law("voi", sends=parameter.policy)
        raise ArgumentError(f"policy: unknown name {name!r}; expected one of {POLICIES}")
    if callable(policy):
        return _Law(getattr(policy, "__name__", "callable"), sends=policy)
    raise ArgumentError(
        "policy: expected a name, a (name, parameter) tuple, a Solution or a callable, "
        f"got {type(policy).__name__}"
    )


def _decide(law: _Law, k: int, e: np.ndarray, weight, A) -> np.ndarray:
    """delta at step k for the states e, shape (B, n) -> bool (B,)."""
    if law.period is not None:
        return np.full(e.shape[0], k % law.period == 0)
    if law.family is not None:
        return _score(law.family, e, weight, A) >= law.parameter
    delta = np.asarray(law.sends(e))
    if delta.shape != e.shape[:1]:
        raise ArgumentError(
            f"policy: {law.name} returned shape {delta.shape} for states of shape {e.shape}; "
            f"expected {e.shape[:1]}"
        )
    if delta.dtype != bool:
        raise ArgumentError(f"policy: {law.name} must return booleans, got dtype {delta.dtype}")
    return delta


# ----------------------------------------------------------------- input checks


def _check_theta(theta) -> float:
    if isinstance(theta, (bool, np.bool_)):
        raise ArgumentError(f"theta: must be a number, got {theta!r}")
    try:
        value = float(theta)
    except (TypeError, ValueError):
        raise ArgumentError(f"theta: must be a number, got {theta!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ArgumentError(f"theta: must be finite and > 0, got {theta!r}")
    return value


def _check_count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ArgumentError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


# -------------------------------------------------------------- time domain


@dataclass(frozen=True)
class Evaluation:
    """The time-domain Monte Carlo estimate of one law at one theta.

    Attributes
    ----------
    cost : float
        J, the average cost per step; exactly ``theta * rate + regulation``.
    cost_std : float
        Standard deviation over trials of each trial's average cost (the paper's band).
    cost_se : float
        Standard error of ``cost``: ``cost_std / sqrt(trials)``.
    rate : float
        Average of delta.
    regulation : float
        Average of (1 - delta) e'We.
    theta : float
    policy : str
        The law's name ("voi", "quadratic", ..., or the callable's name).
    parameter : float or None
        eta, N or theta (greedy); None for voi and callables.
    delay : str
    trials, horizon : int
    seed : tuple
        (entropy, spawn_key) of the seed the trials' streams were derived from.
    method : str
    """

    cost: float
    cost_std: float
    cost_se: float
    rate: float
    regulation: float
    theta: float
    policy: str
    parameter: float | None
    delay: str
    trials: int
    horizon: int
    seed: tuple
    method: str = "time domain: independent runs from e = 0, one random stream per trial"


def _standard_noise(root, purpose: int, trials: Sequence[int], horizon: int, n: int) -> np.ndarray:
    """Standard normal draws for the given trials, shape (len(trials), horizon, n)."""
    standard = np.empty((len(trials), horizon, n))
    for row, trial in enumerate(trials):
        _generator(root, purpose, trial).standard_normal(out=standard[row])
    return standard


def _apply(matrix: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """matrix @ columns for states stored as columns, shape (n, B): rounds as _matvec."""
    out = np.empty((matrix.shape[0],) + columns.shape[1:])
    for i in range(matrix.shape[0]):
        row = out[i]
        np.multiply(columns[0], matrix[i, 0], out=row)
        for j in range(1, columns.shape[0]):
            row += columns[j] * matrix[i, j]
    return out


def _column_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = a[0] * b[0]
    for j in range(1, a.shape[0]):
        out += a[j] * b[j]
    return out


def _run_mismatch(model: Model, weight, law: _Law, factor: np.ndarray, standard: np.ndarray):
    """Simulate e from 0 under ``law``; returns per-trial (sends, waiting-cost sum).

    ``standard`` holds the trials' draws, shape (B, horizon, n); xi = factor @ draw.
    Vectorised over trials, one step at a time. The states are held as columns
    (n, B), which numpy runs faster than rows; the policy still sees rows (B, n).
    """
    A = model.plant.A
    count, horizon, n = standard.shape
    draws = np.ascontiguousarray(standard.transpose(1, 2, 0))  # (horizon, n, B)
    sends = np.zeros(count, dtype=np.int64)
    regulation = np.zeros(count)
    e = np.zeros((n, count))
    for k in range(horizon):
        quadratic_form = _column_dot(e, _apply(weight, e))
        moved = _apply(A, e)
        if law.family == "quadratic":
            delta = quadratic_form >= law.parameter
        elif law.family == "norm_Ae":
            delta = np.sqrt(_column_dot(moved, moved)) >= law.parameter
        elif law.family == "norm_e":
            delta = np.sqrt(_column_dot(e, e)) >= law.parameter
        else:
            seen = e.T.view()
            seen.flags.writeable = False
            delta = _decide(law, k, seen, weight, A)
        sends += delta
        regulation += np.where(delta, 0.0, quadratic_form)
        xi = _apply(factor, draws[k])
        moved += xi
        np.copyto(moved, xi, where=delta)
        e = moved
    return sends, regulation


def _chunks(trials: int, chunk: int | None, horizon: int, n: int):
    if chunk is None:
        chunk = max(1, _MEMORY_FLOATS // (horizon * n))
    chunk = _check_count("chunk", chunk)
    for start in range(0, trials, chunk):
        yield range(start, min(start + chunk, trials))


def _summary(theta: float, sends: np.ndarray, waited: np.ndarray, horizon: int):
    """(cost, cost_std, cost_se, rate, regulation) from per-trial send counts and waiting costs."""
    trials = sends.size
    rate = float(np.sum(sends)) / (trials * horizon)  # exact for a whole number of sends
    regulation = float(np.mean(waited / horizon))
    per_trial = theta * (sends / horizon) + waited / horizon
    std = float(np.std(per_trial, ddof=1)) if trials > 1 else math.nan
    return theta * rate + regulation, std, std / math.sqrt(trials), rate, regulation


def evaluate(
    model: Model,
    theta: float,
    policy,
    *,
    trials: int,
    horizon: int,
    seed,
    delay: str = "one-step",
    chunk: int | None = None,
) -> Evaluation:
    """Time-domain Monte Carlo of one law: ``trials`` runs of ``horizon`` steps from e = 0.

    e[k+1] = (1 - delta[k]) A e[k] + xi[k], xi ~ N(0, Xi), with stage cost
    theta * delta + (1 - delta) e'We, W = ``model.weight(delay)``.

    Parameters
    ----------
    model : Model
    theta : float
        Price of one transmission, > 0.
    policy : str, tuple, Solution or callable
        See the module docstring. A callable gets e of shape (B, n) and returns bool (B,).
    trials : int
        Independent runs; trial i uses its own stream, so results are the same for any
        ``chunk``.
    horizon : int
        Steps per run.
    seed : int or numpy.random.SeedSequence
    delay : {"one-step", "none"}
    chunk : int, optional
        Trials simulated at once (memory only: the result does not depend on it).
        Default: as many as need about 64 MB of noise.

    Returns
    -------
    Evaluation
    """
    delay = _check_delay(delay)
    theta = _check_theta(theta)
    trials = _check_count("trials", trials)
    horizon = _check_count("horizon", horizon)
    root = _root(seed)
    law = _resolve(policy, theta)
    weight = model.weight(delay)
    factor = _psd_sqrt(model.Xi)
    sends = np.empty(trials, dtype=np.int64)
    regulation = np.empty(trials)
    for block in _chunks(trials, chunk, horizon, model.n):
        standard = _standard_noise(root, _TIME_DOMAIN, block, horizon, model.n)
        sends[block.start:block.stop], regulation[block.start:block.stop] = _run_mismatch(
            model, weight, law, factor, standard
        )
    cost, std, se, rate, regulation_mean = _summary(theta, sends, regulation, horizon)
    return Evaluation(
        cost=cost, cost_std=std, cost_se=se, rate=rate, regulation=regulation_mean, theta=theta,
        policy=law.name, parameter=law.parameter, delay=delay, trials=trials, horizon=horizon,
        seed=_seed_record(root),
    )


# ------------------------------------------------------------------- periodic


def periodic_curve(model: Model, theta, periods, *, delay: str = "one-step"):
    """The exact average cost of sending every N-th step.

    J(N) = (theta + sum_{j=1}^{N-1} tr(W Pi_j)) / N, Pi_1 = Xi, Pi_{j+1} = A Pi_j A' + Xi.

    Parameters
    ----------
    model : Model
    theta : float or array_like, shape (T,)
    periods : array_like of int, shape (K,)
        Each N >= 1.
    delay : {"one-step", "none"}

    Returns
    -------
    cost, rate, regulation : ndarray, shape (T, K) (or (K,) for a scalar theta)
        cost = theta * rate + regulation, rate = 1/N.
    """
    delay = _check_delay(delay)
    periods = np.asarray(periods)
    if periods.ndim != 1 or periods.size == 0 or np.any(periods < 1) or np.any(periods != np.round(periods)):
        raise ArgumentError(f"periods: must be a 1-D array of integers >= 1, got {periods!r}")
    periods = periods.astype(np.int64)
    scalar = np.ndim(theta) == 0
    thetas = np.atleast_1d(np.asarray(theta, dtype=float))
    weight = model.weight(delay)
    A, Xi = model.plant.A, model.Xi
    longest = int(periods.max())
    # waiting[N] = sum_{j=1}^{N-1} tr(W Pi_j)
    waiting = np.zeros(longest + 1)
    covariance = Xi.copy()
    for N in range(2, longest + 1):
        waiting[N] = waiting[N - 1] + float(np.sum(weight * covariance))
        covariance = A @ covariance @ A.T + Xi
    rate = np.broadcast_to(1.0 / periods, (thetas.size, periods.size))
    regulation = np.broadcast_to(waiting[periods] / periods, (thetas.size, periods.size))
    cost = thetas[:, None] * rate + regulation
    if scalar:
        return cost[0], rate[0].copy(), regulation[0].copy()
    return cost, rate.copy(), regulation.copy()


# -------------------------------------------------------------------- renewal


def _excursions(model, weight, families, grids, size, rng, factor, max_steps, stop_cost=math.inf):
    """Simulate ``size`` excursions of e without sending, from e_1 = xi.

    Excursion i stops once its running maximum of every family's score has passed that
    family's largest eta (or its waiting cost reached ``stop_cost``), or after
    ``max_steps`` steps. For eta = grids[f][k] the cycle of the law "send when
    score >= eta" has length tau = the first step j whose running maximum is >= eta and
    regulation R = the waiting cost of steps 1..tau-1. The excursions are vectorised;
    those that have stopped drop out.

    Returns
    -------
    sums : ndarray, shape (F, 5, K)
        Sums over the excursions of tau, tau^2, R, R^2 and R tau per threshold
        (K = the longest grid).
    censored : ndarray, shape (F, K)
        How many excursions did not reach the threshold (counted as if they sent at
        the step after they stopped, so their tau and R are lower bounds).
    steps : int
        Excursion steps simulated.
    """
    A = model.plant.A
    n = model.n
    sizes = [len(g) for g in grids]
    # Per family: (lo, hi, tau, R, censored) -- thresholds lo..hi-1 get (tau, R).
    events = [[] for _ in families]
    e = _apply(factor, rng.standard_normal((n, size)))  # states as columns, (n, active)
    waited = np.zeros(size)
    running = [np.full(size, -np.inf) for _ in families]
    passed = [np.zeros(size, dtype=np.intp) for _ in families]
    steps = 0
    step = 1
    while True:
        steps += e.shape[1]
        done = np.ones(e.shape[1], dtype=bool)
        quadratic_form = _column_dot(e, _apply(weight, e))
        moved = _apply(A, e)
        for f, family in enumerate(families):
            if family == "quadratic":
                score = quadratic_form
            elif family == "norm_Ae":
                score = np.sqrt(_column_dot(moved, moved))
            else:
                score = np.sqrt(_column_dot(e, e))
            np.maximum(running[f], score, out=running[f])
            now = np.searchsorted(grids[f], running[f], side="right")
            advanced = now > passed[f]
            if advanced.any():
                events[f].append((passed[f][advanced], now[advanced], step, waited[advanced], False))
            passed[f] = now
            done &= now == sizes[f]
        waited = waited + quadratic_form
        if step == max_steps:
            done[:] = True
        else:
            done |= waited >= stop_cost
        if done.any():
            for f in range(len(families)):
                open_ = done & (passed[f] < sizes[f])
                if open_.any():
                    events[f].append(
                        (passed[f][open_], np.full(int(open_.sum()), sizes[f]), step + 1, waited[open_], True)
                    )
            keep = ~done
            if not keep.any():
                break
            moved, waited = moved[:, keep], waited[keep]
            running = [r[keep] for r in running]
            passed = [p[keep] for p in passed]
        e = moved + _apply(factor, rng.standard_normal((n, moved.shape[1])))
        step += 1

    K = max(sizes)
    sums = np.zeros((len(families), 5, K))
    censored = np.zeros((len(families), K))
    for f, size_f in enumerate(sizes):
        if not events[f]:
            continue
        lo = np.concatenate([event[0] for event in events[f]])
        hi = np.concatenate([event[1] for event in events[f]])
        tau = np.concatenate([np.full(len(event[0]), float(event[2])) for event in events[f]])
        R = np.concatenate([event[3] for event in events[f]])
        flag = np.concatenate([np.full(len(event[0]), float(event[4])) for event in events[f]])
        for row, value in enumerate((tau, tau * tau, R, R * R, R * tau, flag)):
            # A difference array: +value at lo, -value at hi, summed up.
            difference = np.bincount(lo, value, size_f + 1) - np.bincount(hi, value, size_f + 1)
            total = np.cumsum(difference)[:size_f]
            if row < 5:
                sums[f, row, :size_f] = total
            else:
                censored[f, :size_f] = total
    return sums, censored, steps


def _ratio_estimates(sums: np.ndarray, count: int, thetas: np.ndarray):
    """Renewal-reward estimates from the excursion sums of one family, shape (5, K).

    Returns cost, rate, regulation, se, each of shape (T, K).
    """
    tau, tau2, R, R2, Rtau = sums / count
    rate = 1.0 / tau
    regulation = R / tau
    cost = thetas[:, None] * rate + regulation
    correction = count / (count - 1) if count > 1 else math.nan
    var_tau = np.clip(tau2 - tau * tau, 0, None) * correction
    var_R = np.clip(R2 - R * R, 0, None) * correction
    cov = (Rtau - R * tau) * correction
    # Y = theta + R - J tau has mean zero; the delta method gives Var(J) = Var(Y) / (N E tau^2).
    var_Y = var_R + cost**2 * var_tau - 2 * cost * cov
    se = np.sqrt(np.clip(var_Y, 0, None) / count) / tau
    return cost, rate, regulation, se


@dataclass(frozen=True)
class Curves:
    """The search curves of several laws over a range of thetas.

    Arrays are indexed (family, theta, k); k runs over the ``parameters`` points of the
    family's range, the same for every theta. (Fixed ``grids`` of different lengths are
    padded: param and the estimates NaN, cost inf.)

    Attributes
    ----------
    families : tuple of str, length F
    thetas : ndarray, shape (T,)
    param : ndarray, shape (F, T, K)
        eta for the threshold families, N for periodic.
    cost, rate, regulation : ndarray, shape (F, T, K)
        cost = theta * rate + regulation exactly.
    se : ndarray, shape (F, T, K)
        Standard error of cost (0 for the exact periodic curve).
    censored : ndarray, shape (F, T, K)
        Fraction of excursions that had not reached the threshold after ``max_steps``
        steps (counted as sending at step max_steps + 1: a bias downward where it is not 0).
    best : ndarray of int, shape (F, T)
        Index k of the lowest cost per (family, theta).
    excursions : int
        Excursions the renewal estimates rest on.
    max_steps : int
    delay : str
    seed : tuple
        (entropy, spawn_key) of the seed.
    rounds : int
        Ranges tried by the automatic choice (1 when every optimum lay inside the first).
    steps : int
        Excursion steps simulated in the final round.
    methods : tuple of str, length F
        "renewal" or "exact" per family.
    """

    families: tuple
    thetas: np.ndarray
    param: np.ndarray
    cost: np.ndarray
    rate: np.ndarray
    regulation: np.ndarray
    se: np.ndarray
    censored: np.ndarray
    best: np.ndarray
    excursions: int
    max_steps: int
    delay: str
    seed: tuple
    rounds: int
    steps: int
    methods: tuple

    def index(self, family: str) -> int:
        """Position of ``family`` along the first axis."""
        try:
            return self.families.index(family)
        except ValueError:
            raise KeyError(f"family {family!r} not in {self.families}") from None

    def _at_best(self, array: np.ndarray) -> np.ndarray:
        return np.take_along_axis(array, self.best[..., None], axis=-1)[..., 0]

    @property
    def best_param(self) -> np.ndarray:
        """Best parameter, shape (F, T)."""
        return self._at_best(self.param)

    @property
    def best_cost(self) -> np.ndarray:
        """Cost at the best parameter on the curve, shape (F, T); biased low by the search."""
        return self._at_best(self.cost)


def _check_thetas(thetas) -> np.ndarray:
    array = np.atleast_1d(np.asarray(thetas, dtype=float))
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise ArgumentError(f"thetas: must be a non-empty 1-D array of finite values > 0, got {thetas!r}")
    return array


def _check_grid(family: str, grid) -> np.ndarray:
    array = np.asarray(grid, dtype=float)
    if array.ndim != 1 or array.size < 1 or not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ArgumentError(f"grids[{family!r}]: must be a 1-D array of finite values >= 0")
    if np.any(np.diff(array) <= 0):
        raise ArgumentError(f"grids[{family!r}]: must be strictly increasing")
    if family == "periodic" and np.any((array != np.round(array)) | (array < 1)):
        raise ArgumentError("grids['periodic']: periods must be integers >= 1")
    return array


def _scale(model: Model, weight: np.ndarray, family: str) -> float:
    """The typical score of xi, the state right after a send."""
    Xi, A = model.Xi, model.plant.A
    value = {
        "quadratic": float(np.sum(weight * Xi)),
        "norm_Ae": math.sqrt(max(float(np.trace(A @ Xi @ A.T)), 0.0)),
        "norm_e": math.sqrt(max(float(np.trace(Xi)), 0.0)),
    }[family]
    return value if value > 0 else 1.0


def _pilot_ranges(model, weight, families, thetas, root, factor, max_steps):
    """First ranges per family from a small wide run: the optima over theta, widened."""
    grids = []
    for family in families:
        scale = _scale(model, weight, family)
        span = (1e-4, 1e5) if family == "quadratic" else (1e-2, 10**2.5)
        grids.append(scale * np.geomspace(*span, _PILOT_POINTS))
    sums, censored, _ = _excursions(
        model, weight, families, grids, _PILOT_EXCURSIONS, _generator(root, _PILOT, 0), factor,
        max_steps, stop_cost=_PILOT_STOP_COST * float(thetas.max()),
    )
    ranges = []
    for f, grid in enumerate(grids):
        cost = _ratio_estimates(sums[f], _PILOT_EXCURSIONS, thetas)[0]
        # Thresholds the pilot cut short say little; keep them out of the search.
        usable = censored[f] <= 0.05 * _PILOT_EXCURSIONS
        cost = np.where(usable[None, :], cost, np.inf)
        best = grid[np.argmin(cost, axis=1)]
        ranges.append((float(best.min()) / _RANGE_MARGIN, float(best.max()) * _RANGE_MARGIN))
    return ranges


def _geometric(lo: float, hi: float, parameters: int) -> np.ndarray:
    if hi <= lo:
        hi = lo * 2.0
    return np.geomspace(lo, hi, parameters)


def _periods(longest: int, parameters: int) -> np.ndarray:
    """``parameters`` distinct periods from 1, about geometric up to ``longest``."""
    periods = np.round(np.geomspace(1, max(longest, parameters), parameters))
    for k in range(1, parameters):
        periods[k] = max(periods[k], periods[k - 1] + 1)
    return periods


def _renewal(model, weight, families, grids, thetas, root, factor, max_steps, excursions, target_rse,
             max_excursions):
    """Accumulate blocks of excursions until the target is met (or the fixed count reached)."""
    blocks_sums, blocks_censored = [], []
    count = 0
    steps = 0
    if excursions is not None:
        goal = excursions
    else:
        goal = BLOCK
    while True:
        while count < goal:
            size = min(BLOCK, goal - count)
            block_index = len(blocks_sums)
            sums, censored, block_steps = _excursions(
                model, weight, families, grids, size, _generator(root, _RENEWAL, block_index), factor,
                max_steps,
            )
            blocks_sums.append(sums)
            blocks_censored.append(censored)
            count += size
            steps += block_steps
        total_sums = blocks_sums[0].copy()
        total_censored = blocks_censored[0].copy()
        for sums, censored in zip(blocks_sums[1:], blocks_censored[1:]):
            total_sums += sums
            total_censored += censored
        estimates = [
            _ratio_estimates(total_sums[f, :, : len(g)], count, thetas) for f, g in enumerate(grids)
        ]
        if excursions is not None:
            break
        worst = max(float(np.max(se / cost)) for cost, _, _, se in estimates)
        if worst <= target_rse or count >= max_excursions:
            break
        needed = count * (worst / target_rse) ** 2 * 1.05
        goal = min(max(math.ceil(needed / BLOCK) * BLOCK, count + BLOCK), max_excursions)
    return estimates, total_censored, count, steps


def curves(
    model: Model,
    thetas,
    families: Sequence[str] = ("quadratic", "norm_Ae", "norm_e", "periodic"),
    *,
    parameters: int = 100,
    seed,
    delay: str = "one-step",
    excursions: int | None = None,
    target_rse: float = 2e-3,
    max_excursions: int = 1 << 21,
    max_steps: int = 10_000,
    grids: Mapping[str, object] | None = None,
) -> Curves:
    """Search curves of the threshold families (renewal) and of periodic (exact).

    Each transmission restarts e at xi, so the law "send when s(e) >= eta" runs in
    cycles: J(eta) = (theta + E R(eta)) / E tau(eta), where tau is the first step at
    which the running maximum of s reaches eta and R is the waiting cost before it.
    One batch of excursions (e from xi, never sending) therefore gives every eta, every
    theta and every family at once, on the same random numbers.

    Parameters
    ----------
    model : Model
    thetas : array_like, shape (T,)
        Prices of a transmission, each > 0.
    families : sequence of str
        Any of "quadratic", "norm_Ae", "norm_e" (renewal) and "periodic" (exact).
    parameters : int
        Points per curve (K).
    seed : int or numpy.random.SeedSequence
    delay : {"one-step", "none"}
    excursions : int, optional
        Excursions to simulate. None: add blocks of ``BLOCK`` until every point's
        standard error is within ``target_rse`` of its cost, or ``max_excursions``.
    target_rse : float
        Relative standard error aimed at when ``excursions`` is None.
    max_excursions : int
    max_steps : int
        Excursions still short of a threshold after this many steps are censored.
    grids : mapping of family to array_like, optional
        Fixed increasing parameter values for some families (then K is their length and
        no automatic range is chosen for them). Otherwise each range is chosen
        automatically: a pilot run finds the optima over ``thetas``, and a range whose best
        point lands on an edge is widened and the curves redone.

    Returns
    -------
    Curves
    """
    delay = _check_delay(delay)
    thetas = _check_thetas(thetas)
    parameters = _check_count("parameters", parameters, 2)
    max_steps = _check_count("max_steps", max_steps)
    max_excursions = _check_count("max_excursions", max_excursions)
    if excursions is not None:
        excursions = _check_count("excursions", excursions, 2)
    if not (isinstance(target_rse, (int, float)) and target_rse > 0):
        raise ArgumentError(f"target_rse: must be > 0, got {target_rse!r}")
    families = tuple(families)
    unknown = [f for f in families if f not in FAMILIES and f != "periodic"]
    if not families or unknown or len(set(families)) != len(families):
        raise ArgumentError(
            f"families: must be distinct names from {FAMILIES + ('periodic',)}, got {families!r}"
        )
    grids = dict(grids or {})
    extra = set(grids) - set(families)
    if extra:
        raise ArgumentError(f"grids: families {sorted(extra)} are not in families")
    fixed = {family: _check_grid(family, grid) for family, grid in grids.items()}
    root = _root(seed)
    weight = model.weight(delay)
    factor = _psd_sqrt(model.Xi)
    threshold = tuple(f for f in families if f in FAMILIES)
    auto = tuple(f for f in threshold if f not in fixed)

    ranges = {}
    if auto:
        for family, bounds in zip(auto, _pilot_ranges(
            model, weight, auto, thetas, root, factor, max_steps
        )):
            ranges[family] = bounds
    longest = parameters

    rounds = 0
    results = {}
    steps = count = 0
    renew = bool(threshold)
    while True:
        rounds += 1
        family_grids = {f: fixed[f] if f in fixed else _geometric(*ranges[f], parameters) for f in threshold}
        if renew:
            estimates, censored, count, steps = _renewal(
                model, weight, threshold, [family_grids[f] for f in threshold], thetas, root, factor,
                max_steps, excursions, target_rse, max_excursions,
            )
            for f, family in enumerate(threshold):
                K = len(family_grids[family])
                results[family] = (family_grids[family],) + estimates[f] + (censored[f, :K] / count,)
        if "periodic" in families:
            periods = fixed.get("periodic", _periods(longest, parameters))
            cost, rate, regulation = periodic_curve(model, thetas, periods, delay=delay)
            zeros = np.zeros_like(cost)
            results["periodic"] = (periods, cost, rate, regulation, zeros, zeros[0])

        widened = renew = False
        if rounds < _MAX_ROUNDS:
            for family in auto:
                grid, cost, _, _, _, censored_fraction = results[family]
                best = np.argmin(cost, axis=1)
                lo, hi = ranges[family]
                tau0 = 1.0 / results[family][2][0]  # mean cycle length at the lowest eta
                if np.any(best == 0) and tau0 - 1.0 > _FLAT_LEFT:
                    lo /= _WIDEN
                    widened = renew = True
                if np.any(best == len(grid) - 1) and censored_fraction[-1] < _CENSORED_EDGE:
                    hi *= _WIDEN
                    widened = renew = True
                ranges[family] = (lo, hi)
            if "periodic" in families and "periodic" not in fixed:
                best = np.argmin(results["periodic"][1], axis=1)
                if np.any(best == len(results["periodic"][0]) - 1):
                    longest = int(longest * _WIDEN)
                    widened = True
        if not widened:
            break

    K = max(len(results[f][0]) for f in families)

    def stack(position, fill):
        out = np.full((len(families), thetas.size, K), fill, dtype=float)
        for f, family in enumerate(families):
            value = results[family][position]
            width = value.shape[-1]
            out[f, :, :width] = np.broadcast_to(value, (thetas.size, width))
        return out

    cost = stack(1, np.inf)
    return Curves(
        families=families, thetas=thetas, param=stack(0, np.nan), cost=cost, rate=stack(2, np.nan),
        regulation=stack(3, np.nan), se=stack(4, np.nan), censored=stack(5, np.nan),
        best=np.argmin(cost, axis=2), excursions=count, max_steps=max_steps, delay=delay,
        seed=_seed_record(root), rounds=rounds, steps=steps,
        methods=tuple("exact" if f == "periodic" else "renewal" for f in families),
    )


# ------------------------------------------------------------- best parameters


@dataclass(frozen=True)
class BestCosts:
    """The time-domain cost of every law at its best parameter, per theta.

    Arrays are indexed (policy, theta).

    Attributes
    ----------
    policies : tuple of str, length P
        The searched families of the curves, then "greedy", then "voi" when solutions
        were given.
    thetas : ndarray, shape (T,)
    param : ndarray, shape (P, T)
        The best parameter found by the search; theta for greedy, NaN for voi.
    search_cost : ndarray, shape (P, T)
        The curve's cost at that parameter (biased low by the search); NaN for greedy
        and voi.
    cost, cost_std, cost_se, rate, regulation : ndarray, shape (P, T)
        As in ``Evaluation``, on random numbers independent of the search.
    trials, horizon : int
    delay : str
    seed : tuple
        (entropy, spawn_key); theta index t runs on the child key (5, t), shared by all
        policies at that theta so that their differences are sharp.
    """

    policies: tuple
    thetas: np.ndarray
    param: np.ndarray
    search_cost: np.ndarray
    cost: np.ndarray
    cost_std: np.ndarray
    cost_se: np.ndarray
    rate: np.ndarray
    regulation: np.ndarray
    trials: int
    horizon: int
    delay: str
    seed: tuple

    def index(self, policy: str) -> int:
        try:
            return self.policies.index(policy)
        except ValueError:
            raise KeyError(f"policy {policy!r} not in {self.policies}") from None


def best_costs(
    model: Model,
    curves: Curves,
    *,
    trials: int,
    horizon: int,
    seed,
    solutions: Sequence | None = None,
    chunk: int | None = None,
) -> BestCosts:
    """Evaluate every law at its best parameter with the time-domain protocol.

    The search picks the lowest point of a noisy curve, so the curve's own value there is
    biased low; this evaluation uses streams independent of the search (different
    spawn keys), so the reported cost carries no selection bias.

    Parameters
    ----------
    model : Model
    curves : Curves
        From ``curves``; its families, thetas and delay are used.
    trials, horizon : int
        The protocol, as in ``evaluate``.
    seed : int or numpy.random.SeedSequence
    solutions : sequence of Solution, optional
        One value-iteration Solution per theta of ``curves`` (same theta and delay);
        adds the voi law.
    chunk : int, optional
        As in ``evaluate``.

    Returns
    -------
    BestCosts
    """
    root = _root(seed)
    thetas = curves.thetas
    if solutions is not None:
        solutions = list(solutions)
        if len(solutions) != thetas.size:
            raise ArgumentError(f"solutions: expected one per theta ({thetas.size}), got {len(solutions)}")
        for t, solution in enumerate(solutions):
            if not _is_solution(solution):
                raise ArgumentError(f"solutions[{t}]: not a value-iteration Solution")
            if not math.isclose(solution.theta, thetas[t], rel_tol=1e-12) or solution.delay != curves.delay:
                raise ArgumentError(
                    f"solutions[{t}]: solved for theta={solution.theta}, delay={solution.delay!r}; "
                    f"the curves have theta={thetas[t]}, delay={curves.delay!r}"
                )
    policies = tuple(curves.families) + ("greedy",) + (("voi",) if solutions is not None else ())
    shape = (len(policies), thetas.size)
    fields = {name: np.full(shape, np.nan) for name in (
        "param", "search_cost", "cost", "cost_std", "cost_se", "rate", "regulation"
    )}
    best_param, best_cost = curves.best_param, curves.best_cost
    for t, theta in enumerate(thetas):
        theta_seed = _child(root, _BEST, t)
        for p, policy in enumerate(policies):
            if policy in curves.families:
                f = curves.index(policy)
                spec = (policy, best_param[f, t])
                fields["param"][p, t] = best_param[f, t]
                fields["search_cost"][p, t] = best_cost[f, t]
            elif policy == "greedy":
                spec = "greedy"
                fields["param"][p, t] = theta
            else:
                spec = solutions[t]
            result = evaluate(
                model, float(theta), spec, trials=trials, horizon=horizon, seed=theta_seed,
                delay=curves.delay, chunk=chunk,
            )
            for name in ("cost", "cost_std", "cost_se", "rate", "regulation"):
                fields[name][p, t] = getattr(result, name)
    return BestCosts(
        policies=policies, thetas=thetas.copy(), trials=int(trials), horizon=int(horizon),
        delay=curves.delay, seed=_seed_record(root), **fields,
    )


# ---------------------------------------------------------------- closed loop


@dataclass(frozen=True)
class ClosedLoop:
    """A simulation of the whole plant under one law.

    Attributes
    ----------
    psi : float
        Average of x'Qx + u'Ru + theta * delta per step; should equal base + J.
    psi_std, psi_se : float
        Standard deviation over trials of each trial's average, and the standard error.
    lqg : float
        Average of x'Qx + u'Ru (psi = lqg + theta * rate).
    rate : float
    regulation : float
        Average of (1 - delta) e'We along the same runs, so that
        ``scheduling_cost = theta * rate + regulation`` is the J these runs saw.
    scheduling_cost : float
    base : float
        ``model.base_for(delay)``, the part of Psi no schedule changes.
    theta : float
    policy : str
    parameter : float or None
    delay : str
    trials, horizon, burn_in : int
        ``burn_in`` steps ran before the ``horizon`` measured ones.
    seed : tuple
    """

    psi: float
    psi_std: float
    psi_se: float
    lqg: float
    rate: float
    regulation: float
    scheduling_cost: float
    base: float
    theta: float
    policy: str
    parameter: float | None
    delay: str
    trials: int
    horizon: int
    burn_in: int
    seed: tuple
    method: str = (
        "closed loop: plant, steady Kalman filter, remote predictor, u = -L xc, scheduler; "
        "x0 - xs0 ~ N(0, P_post), xs0 = xc0 = 0, one random stream per trial"
    )


def _burn_in(model: Model) -> int:
    """Steps for the closed loop's slowest mode to decay by 1e-6."""
    plant = model.plant
    radius = float(np.max(np.abs(np.linalg.eigvals(plant.A - plant.B @ model.L))))
    if not 0 < radius < 1:
        return 200
    return int(min(max(math.ceil(math.log(1e-6) / math.log(radius)), 20), 10_000))


def closed_loop(
    model: Model,
    theta: float,
    policy,
    *,
    trials: int,
    horizon: int,
    seed,
    delay: str = "one-step",
    burn_in: int | None = None,
) -> ClosedLoop:
    """Simulate the networked loop of MODEL.md section 1 under a scheduling law.

    Per step k: the scheduler sees e = xc - xs and decides delta; u = -L xc (with the
    one-step delay) or u = -L xc+ with xc+ = xs if delta else xc (delay "none"); the
    plant moves, the sensor's steady Kalman filter updates xs, and the remote predictor
    moves xc to A (delta xs + (1 - delta) xc) + B u.

    Parameters
    ----------
    model : Model
    theta : float
    policy : str, tuple, Solution or callable
        As in ``evaluate``; it sees e of shape (trials, n).
    trials, horizon : int
        Independent runs, and the measured steps of each.
    seed : int or numpy.random.SeedSequence
    delay : {"one-step", "none"}
    burn_in : int, optional
        Steps run before measuring. None: until the slowest closed-loop mode of
        A - BL has decayed by 1e-6.

    Returns
    -------
    ClosedLoop
    """
    delay = _check_delay(delay)
    theta = _check_theta(theta)
    trials = _check_count("trials", trials)
    horizon = _check_count("horizon", horizon)
    burn_in = _burn_in(model) if burn_in is None else _check_count("burn_in", burn_in, 0)
    root = _root(seed)
    law = _resolve(policy, theta)
    plant = model.plant
    A, B, C, Q, R = plant.A, plant.B, plant.C, plant.Q, plant.R
    L, K = model.L, model.K
    weight = model.weight(delay)
    n, p = plant.n, plant.p
    steps = burn_in + horizon
    w_factor, v_factor, start_factor = _psd_sqrt(plant.W), _psd_sqrt(plant.V), _psd_sqrt(model.P_post)

    start = np.empty((trials, n))
    w = np.empty((steps, trials, n))
    v = np.empty((steps, trials, p))
    for trial in range(trials):
        rng = _generator(root, _CLOSED_LOOP, trial)
        start[trial] = rng.standard_normal(n)
        w[:, trial, :] = rng.standard_normal((steps, n))
        v[:, trial, :] = rng.standard_normal((steps, p))
    x = _matvec(start_factor, start)
    xs = np.zeros((trials, n))
    xc = np.zeros((trials, n))
    lqg = np.zeros(trials)
    sends = np.zeros(trials, dtype=np.int64)
    regulation = np.zeros(trials)
    for k in range(steps):
        e = xc - xs
        delta = _decide(law, k, e, weight, A)
        remote = np.where(delta[:, None], xs, xc)
        u = -_matvec(L, xc if delay == "one-step" else remote)
        if k >= burn_in:
            lqg += _quadratic(x, Q) + _quadratic(u, R)
            sends += delta
            regulation += np.where(delta, 0.0, _quadratic(e, weight))
        x = _matvec(A, x) + _matvec(B, u) + _matvec(w_factor, w[k])
        y = _matvec(C, x) + _matvec(v_factor, v[k])
        predicted = _matvec(A, xs) + _matvec(B, u)
        xs = predicted + _matvec(K, y - _matvec(C, predicted))
        xc = _matvec(A, remote) + _matvec(B, u)
    lqg /= horizon
    psi_trials = lqg + theta * (sends / horizon)
    psi_std = float(np.std(psi_trials, ddof=1)) if trials > 1 else math.nan
    mean_rate = float(np.sum(sends)) / (trials * horizon)
    mean_regulation = float(np.mean(regulation / horizon))
    mean_lqg = float(np.mean(lqg))
    return ClosedLoop(
        psi=mean_lqg + theta * mean_rate, psi_std=psi_std, psi_se=psi_std / math.sqrt(trials),
        lqg=mean_lqg, rate=mean_rate, regulation=mean_regulation,
        scheduling_cost=theta * mean_rate + mean_regulation, base=model.base_for(delay),
        theta=theta, policy=law.name, parameter=law.parameter, delay=delay, trials=trials,
        horizon=horizon, burn_in=burn_in, seed=_seed_record(root),
    )
