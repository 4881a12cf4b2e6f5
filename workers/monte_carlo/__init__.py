"""Monte Carlo evaluation of scheduling laws (docs/model.md sections 5 and 6).

The public face of a package of one job per module:

``seeds``
    Every random stream, derived from the caller's seed and the task's coordinates.
``_kernels``
    The arithmetic of the simulation loops (states held as columns), private.
``laws``
    The policy grammar: the named laws, the word lists ``POLICIES``, ``FAMILIES`` and
    ``SEARCHED``, and how a policy spec is read.
``_checks``
    The checks of the estimators' arguments, private.
``time_domain``
    ``evaluate``, the paper's protocol: ``trials`` independent runs of ``horizon`` steps
    of the mismatch e from e = 0, for one law at one theta.
``periodic``
    ``periodic_curve``, the exact cost of attempting every N-th step.
``excursions``
    The excursions of e from xi without sending, summed per threshold: one batch serves
    every threshold, every theta and every family (on a lossy link, with the attempts).
``renewal``
    ``curves``, the search curves of the threshold families by the renewal estimator
    on those excursions, beside the periodic family's exact curve.
``best``
    ``best_costs``, every law at the best parameter its curve found, on random numbers
    independent of the search: by renewal cycles (unbiased, the default) or by the
    paper's runs from e = 0 (``ESTIMATORS``).
``loop``
    ``closed_loop`` (``closed_loops`` for several laws side by side), the whole plant (x, the steady Kalman filter, the remote predictor,
    u = -L xc and the scheduler), to check Psi = base + J end to end.

Costs
-----
Every estimate reports the average cost J, the rate (the average of delta) and the
regulation cost, the average of the stage cost's waiting part (1 - delta) e'We. So
J = theta * rate + regulation holds exactly, by construction. (The paper's trade-off
figure writes the regulation measure without the (1 - delta) factor; this package uses
the stage-cost split.)

Speed
-----
Pure numpy, vectorised over trials or excursions, with the states held as columns
(n, B) inside the loops. Compiled kernels (numba) of the same loops measured 2-3x
faster, below the 5x that would justify the dependency; benchmarks/monte_carlo.py
keeps that measurement.

Seeds
-----
Every random function takes ``seed``: an int or a ``numpy.random.SeedSequence``. One
stream per trial for ``evaluate`` and ``closed_loop``, one per block of ``BLOCK``
excursions for ``curves`` (see ``seeds``): results do not depend on how trials are
split into chunks, and the estimators never share numbers. ``task_seed`` folds a
task's coordinates into a seed.
"""
from workers.monte_carlo.best import ESTIMATORS, BestCosts, best_costs
from workers.monte_carlo.laws import FAMILIES, POLICIES, SEARCHED
from workers.monte_carlo.loop import ClosedLoop, closed_loop, closed_loops
from workers.monte_carlo.periodic import periodic_curve
from workers.monte_carlo.renewal import BLOCK, Curves, curves
from workers.monte_carlo.seeds import task_seed
from workers.monte_carlo.time_domain import Evaluation, evaluate

__all__ = [
    "FAMILIES",
    "POLICIES",
    "SEARCHED",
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
    "closed_loops",
    "ESTIMATORS",
]
