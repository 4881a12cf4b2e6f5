"""The cost split of docs/model.md section 5 against a direct simulation written here.

J = theta * rate + regulation, with regulation the average of (1 - delta) e'We. The
estimators build their cost from that split, so checking the sum against its parts
proves nothing. Here each part is checked against ``independent.simulate``, which spells
the stage cost out from docs/model.md alone, on random numbers of its own:

* ``evaluate``'s rate, regulation and cost, law by law;
* ``closed_loop``'s rate and regulation, measured along e = xc - xs of the whole plant:
  the same law must give the same mismatch statistics;
* ``closed_loop``'s lqg (the average of x'Qx + u'Ru) against base + regulation, which is
  what Psi = base + J says once theta * rate is taken off both sides.

Comparisons allow 4 standard errors of the difference, with fixed seeds.
"""
import math

import numpy as np
import pytest

from workers.monte_carlo import closed_loop, evaluate
from workers.problem import Problem

from independent import simulate
from systems import model_of


@pytest.fixture(scope="module")
def paper():
    return model_of("paper")


def quadratic_form(e, weight):
    return np.einsum("ti,ij,tj->t", e, weight, e)


def rules(model):
    """Laws of docs/model.md section 5 as (policy for the code under test, the same law by hand)."""
    A = model.plant.A
    return {
        "greedy": ("greedy", lambda e, theta: quadratic_form(e, model.M) >= theta),
        "quadratic": (("quadratic", 0.4), lambda e, theta: quadratic_form(e, model.M) >= 0.4),
        "norm_Ae": (("norm_Ae", 0.1), lambda e, theta: np.linalg.norm(e @ A.T, axis=1) >= 0.1),
        "norm_e": (("norm_e", 0.08), lambda e, theta: np.linalg.norm(e, axis=1) >= 0.08),
    }


def agree(a, se_a, b, se_b):
    return abs(a - b) <= 4 * math.hypot(se_a, se_b)


@pytest.mark.parametrize("name", ["greedy", "quadratic", "norm_Ae", "norm_e"])
def test_evaluate_rate_regulation_and_cost_equal_a_direct_simulation(paper, name):
    theta, trials, horizon = 0.7, 200, 500
    policy, rule = rules(paper)[name]
    result = evaluate(Problem(paper, theta), policy, trials=trials, horizon=horizon, seed=5)
    direct = simulate(paper, theta, lambda e: rule(e, theta), trials=trials, horizon=horizon, seed=105)
    # Same protocol and sizes: evaluate's standard errors are those of the direct run.
    # Measured: |z| at most 1.23 over the four laws and three fields.
    for field in ("rate", "regulation", "cost"):
        mean, se = direct.mean_and_se(getattr(direct, field))
        assert agree(getattr(result, field), se, mean, se), (field, getattr(result, field), mean, se)
    assert 0 < result.rate < 1 and result.regulation > 0


@pytest.fixture(scope="module", params=[("one-step", 0.5), ("none", 0.3)], ids=["one-step", "none"])
def loops_and_direct(request, paper):
    """Eight closed-loop runs of a quadratic law (their spread gives standard errors), and the
    direct simulation of the same law on the mismatch alone."""
    delay, eta = request.param
    theta = 1.0
    weight = paper.M if delay == "one-step" else paper.Sigma
    loops = [closed_loop(Problem(paper, theta, delay=delay), ("quadratic", eta), trials=25, horizon=400, seed=40 + seed)
             for seed in range(8)]
    direct = simulate(paper, theta, lambda e: quadratic_form(e, weight) >= eta, trials=400,
                      horizon=1000, seed=41, burn_in=50, weight=weight)
    return delay, loops, direct


def mean_and_se_over_runs(values):
    values = np.asarray(values)
    return float(values.mean()), float(values.std(ddof=1) / math.sqrt(values.size))


def test_closed_loop_rate_and_regulation_equal_a_direct_simulation(loops_and_direct):
    """Measured (one-step): regulation 0.1008 +- 0.0003 against 0.1012 +- 0.0002 directly
    (|z| at most 1.6 over both delays and fields); a regulation that also summed e'Me at
    the sends (each >= eta = 0.5, at a rate of 0.23) would exceed 0.21."""
    _, loops, direct = loops_and_direct
    for field in ("rate", "regulation"):
        mean, se = mean_and_se_over_runs([getattr(loop, field) for loop in loops])
        direct_mean, direct_se = direct.mean_and_se(getattr(direct, field))
        assert agree(mean, se, direct_mean, direct_se), (field, mean, se, direct_mean, direct_se)


def test_closed_loop_lqg_is_base_plus_the_direct_regulation(paper, loops_and_direct):
    """Psi = lqg + theta * rate = base + theta * rate + regulation (docs/model.md section 2).

    Measured: z = -1.4 (one-step) and -0.75 (none)."""
    delay, loops, direct = loops_and_direct
    lqg, lqg_se = mean_and_se_over_runs([loop.lqg for loop in loops])
    regulation, regulation_se = direct.mean_and_se(direct.regulation)
    assert lqg_se < 0.1 * regulation  # the check can tell a missing regulation apart
    assert agree(lqg, lqg_se, paper.base_for(delay) + regulation, regulation_se)
