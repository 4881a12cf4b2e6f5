"""The whole plant in closed loop (docs/model.md section 1), to check Psi = base + J end to end."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workers.model import Model
from workers.monte_carlo import _kernels, seeds
from workers.monte_carlo._checks import check_count
from workers.monte_carlo.laws import decide, resolve
from workers.monte_carlo.time_domain import lost_coins
from workers.problem import Problem, check_problem
from workers.stopping import checkpoint

__all__ = ["ClosedLoop", "closed_loop", "closed_loops"]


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
        Average of delta (attempts).
    regulation : float
        Average of (1 - delta gamma) e'We along the same runs, so that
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
    loss : float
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
    loss: float = 0.0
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
    problem: Problem,
    policy,
    *,
    trials: int,
    horizon: int,
    seed,
    burn_in: int | None = None,
) -> ClosedLoop:
    """Simulate the networked loop of docs/model.md section 1 under a scheduling law.

    Per step k: the scheduler sees e = xc - xs and decides delta; u = -L xc (with the
    one-step delay) or u = -L xc+ with xc+ = xs if delta else xc (delay "none"); the
    plant moves, the sensor's steady Kalman filter updates xs, and the remote predictor
    moves xc to A (delta xs + (1 - delta) xc) + B u. On a lossy link delta is the
    attempt, and xc takes xs only when it arrives (``seeds.DROPS`` coins).

    Parameters
    ----------
    problem : Problem
    policy : str, tuple, Solution or callable
        As in ``evaluate``; it sees e of shape (trials, n).
    trials, horizon : int
        Independent runs, and the measured steps of each.
    seed : int or numpy.random.SeedSequence
    burn_in : int, optional
        Steps run before measuring. None: until the slowest closed-loop mode of
        A - BL has decayed by 1e-6.

    Returns
    -------
    ClosedLoop
    """
    return closed_loops(problem, [policy], trials=trials, horizon=horizon, seed=seed, burn_in=burn_in)[0]


def closed_loops(
    problem: Problem,
    policies,
    *,
    trials: int,
    horizon: int,
    seed,
    burn_in: int | None = None,
) -> list[ClosedLoop]:
    """``closed_loop`` of several laws, simulated side by side on the same random numbers.

    Each law's result equals ``closed_loop`` of that law alone with the same arguments,
    bit for bit; together they cost about one law's numpy calls, not one per law.

    Parameters
    ----------
    policies : sequence of policy specs
        As in ``closed_loop``.
    Other parameters as in ``closed_loop``.

    Returns
    -------
    list of ClosedLoop, one per policy
    """
    problem = check_problem(problem)
    model, theta, delay = problem.model, problem.theta, problem.delay
    trials = check_count("trials", trials)
    horizon = check_count("horizon", horizon)
    burn_in = _burn_in(model) if burn_in is None else check_count("burn_in", burn_in, 0)
    root = seeds.root(seed)
    laws = [resolve(policy, theta, problem.loss) for policy in policies]
    plant = model.plant
    A, B, C, Q, R = plant.A, plant.B, plant.C, plant.Q, plant.R
    L, K = model.L, model.K
    weight = problem.weight
    n, p = plant.n, plant.p
    steps = burn_in + horizon
    w_factor, v_factor = _kernels.psd_sqrt(plant.W), _kernels.psd_sqrt(plant.V)
    start_factor = _kernels.psd_sqrt(model.P_post)

    # States as columns (n, laws * trials), law by law; trial i's numbers come from its
    # own stream, and every law sees the same ones.
    start = np.empty((n, trials))
    w = np.empty((steps, n, trials))
    v = np.empty((steps, p, trials))
    for trial in range(trials):
        checkpoint()
        rng = seeds.generator(root, seeds.CLOSED_LOOP, trial)
        start[:, trial] = rng.standard_normal(n)
        w[:, :, trial] = rng.standard_normal((steps, n))
        v[:, :, trial] = rng.standard_normal((steps, p))
    columns = len(laws) * trials
    slices = [slice(i * trials, (i + 1) * trials) for i in range(len(laws))]
    # The noise terms of every step at once: the same numbers entry by entry as step by step.
    noise_w = _kernels.apply(w_factor, w.transpose(1, 0, 2)).transpose(1, 0, 2)
    noise_v = _kernels.apply(v_factor, v.transpose(1, 0, 2)).transpose(1, 0, 2)
    lost = lost_coins(root, seeds.CLOSED_LOOP, range(trials), steps, problem.loss)
    if lost is not None:
        lost = np.tile(lost, (len(laws), 1))  # every law sees the same coins
    x = np.tile(_kernels.apply(start_factor, start), len(laws))
    xs = np.zeros((n, columns))
    xc = np.zeros((n, columns))
    lqg = np.zeros(columns)
    sends = np.zeros(columns, dtype=np.int64)
    regulation = np.zeros(columns)
    delta = np.empty(columns, dtype=bool)
    for k in range(steps):
        checkpoint()
        e = xc - xs
        quadratic_form = _kernels.quadratic(e, weight)
        moved = _kernels.apply(A, e)
        for law, part in zip(laws, slices):
            delta[part] = decide(law, k, e[:, part], quadratic_form[part], moved[:, part])
        delivered = delta if lost is None else delta & ~lost[:, k]
        remote = np.where(delivered, xs, xc)
        u = -_kernels.apply(L, xc if delay == "one-step" else remote)
        if k >= burn_in:
            lqg += _kernels.quadratic(x, Q) + _kernels.quadratic(u, R)
            sends += delta
            regulation += np.where(delivered, 0.0, quadratic_form)
        pushed = _kernels.apply(B, u)
        x = _kernels.apply(A, x) + pushed + np.tile(noise_w[k], len(laws))
        y = _kernels.apply(C, x) + np.tile(noise_v[k], len(laws))
        predicted = _kernels.apply(A, xs) + pushed
        xs = predicted + _kernels.apply(K, y - _kernels.apply(C, predicted))
        xc = _kernels.apply(A, remote) + pushed
    lqg /= horizon
    results = []
    for law, part in zip(laws, slices):
        law_lqg, law_sends = lqg[part], sends[part]
        psi_trials = law_lqg + theta * (law_sends / horizon)
        psi_std = float(np.std(psi_trials, ddof=1)) if trials > 1 else math.nan
        mean_rate = float(np.sum(law_sends)) / (trials * horizon)
        mean_regulation = float(np.mean(regulation[part] / horizon))
        mean_lqg = float(np.mean(law_lqg))
        results.append(ClosedLoop(
            psi=mean_lqg + theta * mean_rate, psi_std=psi_std, psi_se=psi_std / math.sqrt(trials),
            lqg=mean_lqg, rate=mean_rate, regulation=mean_regulation,
            scheduling_cost=theta * mean_rate + mean_regulation, base=model.base_for(delay),
            theta=theta, policy=law.name, parameter=law.parameter, delay=delay, trials=trials,
            horizon=horizon, burn_in=burn_in, seed=seeds.record(root), loss=problem.loss,
        ))
    return results
