"""The fixed point of an affine map by restarted GMRES, checked by the map itself: the
attempt rate's relative values (``solver._attempt_rate``) and the stationary law
(``bellman._Operator.stationary_out_mass``), both fixed points of a fixed law's linear
chain, which the plain iteration approaches only as fast as the chain mixes."""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg

from workers.value_iteration.rules import _KRYLOV, _PLAIN_STEPS


def affine_fixed_point(step, x: np.ndarray, goal, max_calls: int, krylov: bool = True) -> tuple:
    """x = step(x) for an affine ``step`` (x -> b + L x), from ``x``.

    ``goal(x, stepped)`` gives (whether stepped = step(x) is close enough to x, the
    2-norm of stepped - x below which it surely is). The first ``_PLAIN_STEPS`` steps
    are the plain iteration's (x = stepped), which a chain that mixes fast needs no
    more of (4-D plants of W = V = I took 1.1-1.2 times the time with GMRES from the
    start). Then, between checks, GMRES solves (I - L) dx = step(x) - x in cycles of
    ``_KRYLOV`` vectors, each vector one call of ``step``. On the isotropic plants with
    W = V = 1e-3 I, whose no-send regions are many noise deviations across, the chain
    mixes slowly: plain iteration took 98 (3-D) and 109 (4-D) maps for the attempt rate,
    and 128 and 141 steps for the stationary pass of the first grid; this 31 and 29, and
    44 and 32.

    ``krylov`` False: plain steps only, for a grid near the memory limit, where GMRES's
    vectors do not fit (``_Operator.krylov``).

    Returns (stepped at the last check, the calls of ``step``, whether the goal was met
    within ``max_calls``).
    """
    stepped, calls = step(x), 1
    met, atol = goal(x, stepped)
    while not met and calls < (min(_PLAIN_STEPS, max_calls) if krylov else max_calls):
        x = stepped
        stepped, calls = step(x), calls + 1
        met, atol = goal(x, stepped)
    while not met and calls < max_calls:
        base, image = x, stepped

        def matvec(change):
            nonlocal calls
            calls += 1
            return change - (step(base + change) - image)

        system = scipy.sparse.linalg.LinearOperator((x.size, x.size), matvec=matvec, dtype=float)
        change, _ = scipy.sparse.linalg.gmres(system, image - base, rtol=0.0, atol=atol,
                                              restart=max(1, min(_KRYLOV, max_calls - calls - 1)), maxiter=1)
        x = base + change
        stepped, calls = step(x), calls + 1
        met, atol = goal(x, stepped)
    return stepped, calls, met
