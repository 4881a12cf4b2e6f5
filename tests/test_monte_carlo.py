"""The Monte Carlo estimators against the claims of docs/model.md sections 5 and 6.

Each estimator is checked against another that shares none of its code path: the
renewal curves against the time domain, the exact periodic cost against its
simulation, value iteration's J* against the simulated VoI law, and base + J against a
simulation of the whole plant. Statistical comparisons use 3 standard errors, with
fixed seeds, so each one is reproducible.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workers.monte_carlo import _kernels, renewal, seeds
from workers.model import Plant, derive
from workers.monte_carlo import best_costs, closed_loop, closed_loops, curves, evaluate, periodic_curve, task_seed
from workers.problem import Problem


def paper_plant() -> Plant:
    """docs/model.md section 7."""
    return Plant(
        A=[[1.3, 0], [0, -1.1]], B=[[0.1], [0.1]], C=np.eye(2),
        W=0.001 * np.eye(2), V=0.001 * np.eye(2), Q=np.eye(2), R=1,
    )


@pytest.fixture(scope="module")
def paper():
    return derive(paper_plant())


@pytest.fixture(scope="module")
def scalar():
    return derive(Plant(A=1.2, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0))


@pytest.fixture(scope="module")
def paper_voi(paper):
    from workers.value_iteration import solve

    return solve(Problem(paper, 1.0))


def within(a, se_a, b, se_b=0.0, sigmas=3.0):
    """|a - b| <= sigmas standard errors of the difference."""
    return abs(a - b) <= sigmas * math.hypot(se_a, se_b)


# --- renewal against the time domain -------------------------------------------------


@pytest.mark.parametrize(
    "family, eta, delay",
    [
        ("quadratic", 0.5, "one-step"),
        ("norm_Ae", 0.12, "one-step"),
        ("norm_e", 0.1, "one-step"),
        ("quadratic", 0.3, "none"),
    ],
)
def test_renewal_curve_matches_time_domain(paper, family, eta, delay):
    curve = curves(Problem(paper, 1.0, delay=delay), [1.0], (family,), grids={family: [eta]}, excursions=100_000,
                   seed=1)
    simulated = evaluate(Problem(paper, 1.0, delay=delay), (family, eta), trials=200, horizon=5000, seed=2)
    assert within(curve.cost[0, 0, 0], curve.se[0, 0, 0], simulated.cost, simulated.cost_se)
    assert curve.censored[0, 0, 0] == 0
    # Rate is the other half of the split; it must agree too, not only the sum.
    assert abs(curve.rate[0, 0, 0] - simulated.rate) < 0.01 * simulated.rate


def test_renewal_standard_error_matches_the_spread_over_seeds(paper):
    costs, errors = [], []
    for seed in range(40):
        result = curves(Problem(paper, 0.3), [0.3, 3.0], ("quadratic", "norm_e"),
                        grids={"quadratic": [0.5], "norm_e": [0.1]}, excursions=4000, seed=100 + seed)
        costs.append(result.cost[..., 0])
        errors.append(result.se[..., 0])
    ratio = np.std(costs, axis=0, ddof=1) / np.mean(errors, axis=0)
    # 40 samples: the sample std is within about +-40% of the truth at 4 sigma.
    assert np.all((ratio > 0.6) & (ratio < 1.4)), ratio


def test_time_domain_standard_error_matches_the_spread_over_seeds(paper):
    runs = [evaluate(Problem(paper, 1.0), ("norm_e", 0.1), trials=20, horizon=500, seed=200 + s) for s in range(40)]
    ratio = np.std([r.cost for r in runs], ddof=1) / np.mean([r.cost_se for r in runs])
    assert 0.6 < ratio < 1.4, ratio


def test_closed_loop_standard_error_matches_the_spread_over_seeds(paper):
    runs = [closed_loop(Problem(paper, 1.0), ("norm_e", 0.1), trials=8, horizon=300, seed=300 + s) for s in range(40)]
    ratio = np.std([r.psi for r in runs], ddof=1) / np.mean([r.psi_se for r in runs])
    assert 0.6 < ratio < 1.4, ratio


def test_renewal_serves_every_theta_with_the_same_cycles(paper):
    """J(eta, theta) = (theta + E R) / E tau: linear in theta with slope rate."""
    result = curves(Problem(paper, 0.5), [0.5, 1.0, 2.0], ("quadratic",), grids={"quadratic": [0.2, 0.5]},
                    excursions=20_000, seed=3)
    slope = (result.cost[0, 2] - result.cost[0, 0]) / 1.5
    np.testing.assert_allclose(slope, result.rate[0, 0], rtol=1e-12)
    np.testing.assert_array_equal(result.rate[0, 0], result.rate[0, 1])


# --- periodic ------------------------------------------------------------------------


@pytest.mark.parametrize("period", [1, 2, 3, 5])
def test_exact_periodic_cost_equals_its_monte_carlo(paper, period):
    exact, rate, _ = periodic_curve(Problem(paper, 1.0), [period])
    # A horizon that is a multiple of N makes the expectation exact, not only asymptotic.
    simulated = evaluate(Problem(paper, 1.0), ("periodic", period), trials=300, horizon=3000, seed=4)
    assert simulated.rate == rate[0] == 1 / period
    assert within(simulated.cost, simulated.cost_se, exact[0])
    if period == 1:
        assert simulated.cost == 1.0 and simulated.regulation == 0.0


def test_periodic_law_sends_at_step_zero_and_every_Nth_step_after(paper):
    assert evaluate(Problem(paper, 1.0), ("periodic", 2), trials=3, horizon=5, seed=0).rate == 3 / 5
    assert evaluate(Problem(paper, 1.0), ("periodic", 3), trials=3, horizon=5, seed=0).rate == 2 / 5


def test_periodic_curve_in_curves_is_exact(paper):
    result = curves(Problem(paper, 0.5), [0.5, 2.0], ("periodic",), parameters=12, seed=0)
    exact = [periodic_curve(Problem(paper, theta), result.param[0, 0].astype(int))[0] for theta in (0.5, 2.0)]
    np.testing.assert_array_equal(result.cost[0], exact)
    assert np.all(result.se == 0) and np.all(result.censored == 0)
    assert result.methods == ("exact",)


def test_periodic_cost_of_period_2_is_theta_plus_one_step_of_waiting_over_2(paper):
    """J(2) - J(1) = (tr(M Xi) - theta) / 2, written out by hand."""
    cost, _, _ = periodic_curve(Problem(paper, 1.0), [1, 2])
    assert cost[0] == 1.0
    assert math.isclose(cost[1], (1.0 + float(np.trace(paper.M @ paper.Xi))) / 2, rel_tol=1e-12)


# --- the cost split ------------------------------------------------------------------


def always(e):
    return np.ones(e.shape[0], dtype=bool)


@pytest.mark.parametrize(
    "policy",
    ["greedy", ("quadratic", 0.4), ("norm_Ae", 0.1), ("norm_e", 0.08), ("periodic", 3), always],
)
def test_always_sending_costs_theta_and_other_laws_both_send_and_wait(paper, policy):
    # The split J = theta * rate + regulation is how evaluate builds cost; its parts are
    # checked against a direct simulation in test_cost_split_direct.py.
    theta = 0.7
    result = evaluate(Problem(paper, theta), policy, trials=50, horizon=400, seed=5)
    if policy is always:
        assert (result.rate, result.regulation, result.cost) == (1.0, 0.0, theta)
    else:
        assert 0 < result.rate < 1 and result.regulation > 0


# --- relations between laws ----------------------------------------------------------


@pytest.mark.parametrize("delay", ["one-step", "none"])
def test_greedy_equals_the_quadratic_law_at_eta_theta(paper, delay):
    greedy = evaluate(Problem(paper, 0.8, delay=delay), "greedy", trials=100, horizon=500, seed=7)
    quadratic = evaluate(Problem(paper, 0.8, delay=delay), ("quadratic", 0.8), trials=100, horizon=500, seed=7)
    other = evaluate(Problem(paper, 0.8, delay=delay), ("quadratic", 0.7), trials=100, horizon=500, seed=7)
    assert (greedy.cost, greedy.rate, greedy.cost_std) == (quadratic.cost, quadratic.rate, quadratic.cost_std)
    assert greedy.cost != other.cost
    assert greedy.policy == "greedy" and greedy.parameter == 0.8
    spelled_out = evaluate(Problem(paper, 0.8, delay=delay), ("greedy", None), trials=100, horizon=500, seed=7)
    assert spelled_out == greedy


def test_greedy_uses_the_weight_of_the_delay(paper):
    """With delay "none" greedy compares e'Sigma e with theta, not e'Me."""
    by_sigma = evaluate(Problem(paper, 0.5, delay="none"), lambda e: _kernels.quadratic(e.T, paper.Sigma) >= 0.5,
                        trials=40, horizon=300, seed=8)
    greedy = evaluate(Problem(paper, 0.5, delay="none"), "greedy", trials=40, horizon=300, seed=8)
    assert greedy.cost == by_sigma.cost
    assert greedy.cost != evaluate(Problem(paper, 0.5), "greedy", trials=40, horizon=300, seed=8).cost


def test_callable_law_reproduces_the_named_law_bit_for_bit(paper):
    """Each family compares the score docs/model.md section 5 names with eta, nothing else."""
    for family, eta, score in [
        ("quadratic", 0.5, lambda e: _kernels.quadratic(e.T, paper.M)),
        ("norm_Ae", 0.12, lambda e: _kernels.norm(_kernels.apply(paper.plant.A, e.T))),
        ("norm_e", 0.1, lambda e: _kernels.norm(e.T)),
    ]:
        named = evaluate(Problem(paper, 1.0), (family, eta), trials=30, horizon=400, seed=9)
        by_hand = evaluate(Problem(paper, 1.0), lambda e: score(e) >= eta, trials=30, horizon=400, seed=9)
        assert (named.cost, named.cost_std, named.rate) == (by_hand.cost, by_hand.cost_std, by_hand.rate)


def test_scalar_threshold_families_give_the_same_best_cost(scalar):
    result = curves(Problem(scalar, 0.3), [0.3, 1.0, 3.0], ("quadratic", "norm_Ae", "norm_e"), seed=10)
    best = result.best_cost
    # Same random numbers, one law in three parametrisations: only the grids differ.
    np.testing.assert_allclose(best, best[[2, 2, 2]], rtol=5e-4)  # measured 1.7e-4


def test_scalar_threshold_families_coincide_under_the_threshold_map(scalar):
    """For n = 1: e'Me >= M eta^2 iff |Ae| >= |A| eta iff |e| >= eta."""
    eta = np.geomspace(0.05, 0.5, 15)
    M, A = float(scalar.M[0, 0]), abs(float(scalar.plant.A[0, 0]))
    result = curves(
        Problem(scalar, 1.0), [1.0], ("quadratic", "norm_Ae", "norm_e"), excursions=5000, seed=11,
        grids={"quadratic": M * eta**2, "norm_Ae": A * eta, "norm_e": eta},
    )
    np.testing.assert_allclose(result.cost[0], result.cost[2], rtol=1e-12)
    np.testing.assert_allclose(result.cost[1], result.cost[2], rtol=1e-12)


# --- against value iteration -----------------------------------------------------------


def test_voi_monte_carlo_equals_value_iteration_J(paper, paper_voi):
    simulated = evaluate(Problem(paper, 1.0), paper_voi, trials=100, horizon=5000, seed=12)
    assert within(simulated.cost, simulated.cost_se, paper_voi.J)
    assert simulated.policy == "voi" and simulated.parameter is None


def test_best_quadratic_threshold_costs_more_than_voi(paper, paper_voi):
    """docs/model.md section 4: the VoI law is not a level set of e'Me, at a measurable cost."""
    result = curves(Problem(paper, 1.0), [1.0], ("quadratic",), seed=13, target_rse=5e-4)
    f, t = 0, 0
    k = result.best[f, t]
    assert result.best_cost[f, t] > paper_voi.J + 3 * result.se[f, t, k]


# --- closed loop -----------------------------------------------------------------------


def test_closed_loop_psi_equals_base_plus_J_for_the_voi_law(paper, paper_voi):
    loop = closed_loop(Problem(paper, 1.0), paper_voi, trials=200, horizon=2000, seed=14)
    assert within(loop.psi, loop.psi_se, paper.base + paper_voi.J)
    assert loop.base == paper.base


@pytest.mark.parametrize("delay, eta", [("one-step", 0.5), ("none", 0.3)])
def test_closed_loop_psi_equals_base_plus_J_for_a_threshold_law(paper, delay, eta):
    curve = curves(Problem(paper, 1.0, delay=delay), [1.0], ("quadratic",), grids={"quadratic": [eta]},
                   excursions=100_000, seed=15)
    loop = closed_loop(Problem(paper, 1.0, delay=delay), ("quadratic", eta), trials=200, horizon=2000, seed=16)
    assert within(loop.psi, loop.psi_se, paper.base_for(delay) + curve.cost[0, 0, 0], curve.se[0, 0, 0])


# --- seeds -------------------------------------------------------------------------------


@pytest.mark.parametrize("policy", [("norm_e", 0.1), "voi"])
def test_chunked_runs_equal_unchunked_ones(paper, paper_voi, policy):
    policy = paper_voi if policy == "voi" else policy
    whole = evaluate(Problem(paper, 1.0), policy, trials=64, horizon=300, seed=17)
    chunked = evaluate(Problem(paper, 1.0), policy, trials=64, horizon=300, seed=17, chunk=5)
    assert whole == chunked


def test_same_seed_gives_identical_output_and_another_seed_does_not(paper):
    def run(seed):
        return (
            evaluate(Problem(paper, 1.0), ("quadratic", 0.5), trials=20, horizon=300, seed=seed),
            curves(Problem(paper, 1.0), [1.0], ("quadratic", "norm_e"), grids={"quadratic": [0.5], "norm_e": [0.1]},
                   excursions=3000, seed=seed),
            closed_loop(Problem(paper, 1.0), ("quadratic", 0.5), trials=5, horizon=100, seed=seed),
        )

    first, again, other = run(18), run(18), run(19)
    assert first[0] == again[0] and first[2] == again[2]
    np.testing.assert_array_equal(first[1].cost, again[1].cost)
    assert first[0].cost != other[0].cost and first[2].psi != other[2].psi
    assert np.all(first[1].cost != other[1].cost)


def test_task_seed_separates_tasks_and_matches_a_spawn_key(paper):
    a = evaluate(Problem(paper, 1.0), "greedy", trials=10, horizon=200, seed=task_seed(0, 1, 2))
    b = evaluate(Problem(paper, 1.0), "greedy", trials=10, horizon=200,
                 seed=np.random.SeedSequence(0, spawn_key=(1, 2)))
    c = evaluate(Problem(paper, 1.0), "greedy", trials=10, horizon=200, seed=task_seed(0, 1, 3))
    assert a == b and a.cost != c.cost
    assert a.seed == (0, (1, 2))


# --- the search ----------------------------------------------------------------------------


def test_search_meets_the_standard_error_target_with_the_optimum_inside(paper):
    result = curves(Problem(paper, 0.1), [0.1, 1.0, 5.0], ("quadratic", "norm_Ae", "norm_e"), seed=20)
    assert np.max(result.se / result.cost) <= 2e-3
    assert np.all((result.best > 0) & (result.best < result.param.shape[-1] - 1))
    assert np.all(result.censored == 0)
    # The threshold grows with the price of a transmission.
    assert np.all(np.diff(result.best_param, axis=1) > 0)


@pytest.mark.parametrize("first_range", [(1.5, 2.0), (0.05, 0.1)])
def test_a_range_whose_optimum_is_on_its_edge_is_widened(paper, monkeypatch, first_range):
    monkeypatch.setattr(renewal, "_pilot_ranges", lambda *args: [first_range])  # optimum ~0.5 at theta 1
    result = curves(Problem(paper, 1.0), [1.0], ("quadratic",), parameters=30, excursions=20_000, seed=21)
    assert result.rounds > 1
    assert 0 < result.best[0, 0] < 29
    assert result.param[0, 0, 0] < 0.4 < 0.6 < result.param[0, 0, -1]


def test_a_periodic_range_whose_optimum_is_on_its_edge_is_widened(scalar):
    narrow = curves(Problem(scalar, 1.0), [1.0], ("periodic",), parameters=10, seed=0)
    assert narrow.rounds == 1 and narrow.param[0, 0, -1] == 10
    wide = curves(Problem(scalar, 1.0), [1.0, 100.0], ("periodic",), parameters=10, seed=0)
    assert wide.rounds > 1 and wide.param[0, 0, -1] > 10
    assert np.all((wide.best > 0) & (wide.best < 9))
    periods = wide.param[0, 0]
    assert np.all(periods == np.round(periods)) and np.all(np.diff(periods) > 0)


def test_censored_fraction_is_reported(scalar):
    stable = derive(Plant(A=0.5, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0))
    spread = math.sqrt(float(stable.Xi[0, 0]))
    result = curves(Problem(stable, 1.0), [1.0], ("norm_e",), grids={"norm_e": [0.1 * spread, 4 * spread, 50 * spread]},
                    excursions=2000, max_steps=100, seed=22)
    censored = result.censored[0, 0]
    assert censored[0] == 0 and 0 < censored[1] < 1 and censored[2] == 1


def test_best_costs_report_every_law_on_streams_independent_of_the_search(paper, paper_voi):
    result = curves(Problem(paper, 1.0), [1.0], ("quadratic", "norm_e", "periodic"), parameters=30, seed=23)
    report = best_costs(Problem(paper, 1.0), result, trials=100, horizon=1000, seed=23, solutions=[paper_voi],
                        estimator="runs_from_zero")
    assert report.policies == ("quadratic", "norm_e", "periodic", "greedy", "voi")
    q = report.index("quadratic")
    np.testing.assert_array_equal(report.param[q], result.best_param[0])
    np.testing.assert_array_equal(report.search_cost[q], result.best_cost[0])
    assert report.cost[q, 0] != report.search_cost[q, 0]
    alone = evaluate(Problem(paper, 1.0), ("quadratic", result.best_param[0, 0]), trials=100, horizon=1000,
                     seed=seeds.child(seeds.root(23), seeds.BEST, 0))
    assert report.cost[q, 0] == alone.cost
    assert np.isnan(report.param[report.index("voi"), 0])
    assert report.param[report.index("greedy"), 0] == 1.0
    assert report.cost[report.index("voi"), 0] < report.cost[report.index("periodic"), 0]


# --- properties ----------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(theta=st.floats(0.05, 10.0), eta=st.floats(0.0, 2.0), period=st.integers(1, 6))
def test_every_law_reports_a_rate_in_0_1_and_a_nonnegative_regulation(paper, theta, eta, period):
    for policy in [("quadratic", eta), ("periodic", period)]:
        result = evaluate(Problem(paper, theta), policy, trials=4, horizon=60, seed=24)
        assert 0 <= result.rate <= 1 and result.regulation >= 0


# --- refusals --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "policy, message",
    [
        ("bogus", "unknown name"),
        ("voi", "needs its Solution"),
        ("quadratic", "needs a parameter"),
        (("quadratic", -1.0), ">= 0"),
        (("periodic", 0), "integer >= 1"),
        (("periodic", 2.5), "integer >= 1"),
        (("greedy", 1.0), "takes no parameter"),
        (("voi", 3), "needs a value-iteration Solution"),
        (42, "expected a name"),
    ],
)
def test_bad_policy_is_refused(paper, policy, message):
    with pytest.raises(ValueError, match=message):
        evaluate(Problem(paper, 1.0), policy, trials=2, horizon=5, seed=0)


def test_policy_with_the_wrong_output_is_refused(paper):
    with pytest.raises(ValueError, match="returned shape"):
        evaluate(Problem(paper, 1.0), lambda e: np.ones(3, dtype=bool), trials=4, horizon=5, seed=0)
    with pytest.raises(ValueError, match="must return booleans"):
        evaluate(Problem(paper, 1.0), lambda e: np.ones(e.shape[0]), trials=4, horizon=5, seed=0)


def test_policy_cannot_change_the_state_it_sees(paper):
    def meddling(e):
        e[:] = 0.0
        return np.zeros(e.shape[0], dtype=bool)

    with pytest.raises(ValueError):
        evaluate(Problem(paper, 1.0), meddling, trials=4, horizon=5, seed=0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(trials=0), "trials"),
        (dict(horizon=1.5), "horizon"),
        (dict(seed=-1), "seed"),
        (dict(seed="x"), "seed"),
        (dict(delay="two-step"), "delay"),
        (dict(chunk=0), "chunk"),
    ],
)
def test_bad_evaluate_arguments_are_refused(paper, kwargs, message):
    arguments = dict(trials=2, horizon=5, seed=0, delay="one-step") | kwargs
    delay = arguments.pop("delay")
    with pytest.raises(ValueError, match=message):
        evaluate(Problem(paper, 1.0, delay), "greedy", **arguments)


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        (([1.0], ("quadratic", "voi")), {}, "families"),
        (([1.0], ("quadratic", "quadratic")), {}, "families"),
        (([-1.0], ("quadratic",)), {}, "thetas"),
        (([1.0], ("quadratic",)), dict(grids={"quadratic": [0.5, 0.2]}), "increasing"),
        (([1.0], ("quadratic",)), dict(grids={"norm_e": [0.5]}), "not in families"),
        (([1.0], ("periodic",)), dict(grids={"periodic": [1, 2.5]}), "integers"),
        (([1.0], ("quadratic",)), dict(parameters=1), "parameters"),
    ],
)
def test_bad_curves_arguments_are_refused(paper, args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        curves(Problem(paper, 1.0), *args, seed=0, **kwargs)


def test_solutions_for_other_thetas_are_refused(paper, paper_voi):
    result = curves(Problem(paper, 2.0), [2.0], ("periodic",), parameters=5, seed=0)
    with pytest.raises(ValueError, match="theta"):
        best_costs(Problem(paper, 2.0), result, trials=2, horizon=5, seed=0, solutions=[paper_voi])
    with pytest.raises(ValueError, match="one per theta"):
        best_costs(Problem(paper, 2.0), result, trials=2, horizon=5, seed=0, solutions=[])


# --- the stored cost: unbiased renewal estimates at the best parameter -------------------


def test_renewal_cost_of_the_voi_law_is_unbiased_where_runs_from_zero_are_not(paper, paper_voi):
    """At the same 5000 x 100 steps, renewal cycles find J* and runs from e = 0 fall below it.

    A run from e = 0, the cheapest state, pays its start-up once in 100 steps: about
    E h / horizon below J*, many standard errors here.
    """
    search = curves(Problem(paper, 1.0), [1.0], ("quadratic",), parameters=20, seed=30)
    arguments = dict(trials=5000, horizon=100, seed=31, solutions=[paper_voi], policies=("voi",))
    renewal = best_costs(Problem(paper, 1.0), search, **arguments)
    from_zero = best_costs(Problem(paper, 1.0), search, estimator="runs_from_zero", **arguments)
    assert within(renewal.cost[0, 0], renewal.cost_se[0, 0], paper_voi.J)
    assert from_zero.cost[0, 0] < paper_voi.J - 3 * from_zero.cost_se[0, 0]
    assert renewal.cost_se[0, 0] <= from_zero.cost_se[0, 0]  # 1.25 times the steps


@pytest.mark.parametrize("policy, theta", [("greedy", 0.4), ("norm_Ae", 2.0), ("periodic", 1.0)])
def test_renewal_cost_std_is_the_spread_of_long_runs(paper, policy, theta):
    """cost_std of renewal cycles against the std over trials of 1000-step runs (which have
    forgotten their start at e = 0 within a few steps)."""
    search = curves(Problem(paper, theta), [theta], ("norm_Ae", "periodic"), parameters=20, seed=32)
    arguments = dict(trials=400, horizon=1000, seed=33, policies=(policy,))
    renewal = best_costs(Problem(paper, theta), search, **arguments)
    from_zero = best_costs(Problem(paper, theta), search, estimator="runs_from_zero", **arguments)
    # The std over 400 trials is known to about 4%.
    assert renewal.cost_std[0, 0] == pytest.approx(from_zero.cost_std[0, 0], rel=0.15)
    if policy == "periodic":  # exact: the cost itself, and no standard error
        assert renewal.cost_se[0, 0] == 0
        assert within(from_zero.cost[0, 0], from_zero.cost_se[0, 0], renewal.cost[0, 0])


def test_a_laws_estimate_does_not_depend_on_the_thetas_asked_with_it(paper, paper_voi):
    """So the sweep may estimate voi per cell and the other laws per system."""
    search = curves(Problem(paper, 0.5), [0.5, 1.0], ("quadratic", "norm_e", "periodic"), parameters=20, seed=34)
    solve_half = __import__("workers.value_iteration", fromlist=["solve"]).solve(Problem(paper, 0.5))
    arguments = dict(trials=50, horizon=200, seed=35)
    together = best_costs(Problem(paper, 0.5), search, solutions=[solve_half, paper_voi], **arguments)
    threshold = ("quadratic", "norm_e", "greedy")
    for t in range(2):
        for policies in [("voi",), ("periodic",), threshold]:
            alone = best_costs(Problem(paper, 0.5), search, policies=policies, theta_indices=(t,),
                               solutions={t: [solve_half, paper_voi][t]}, **arguments)
            for policy in policies:
                for name in ("cost", "cost_se", "cost_std", "rate"):
                    assert getattr(alone, name)[alone.index(policy), t] == \
                        getattr(together, name)[together.index(policy), t]
                assert np.isnan(alone.cost[alone.index(policy), 1 - t])


def test_closed_loops_side_by_side_equal_each_law_alone(paper, paper_voi):
    laws = [paper_voi, "greedy", ("norm_e", 0.08), ("periodic", 3), always]
    together = closed_loops(Problem(paper, 1.0), laws, trials=8, horizon=150, seed=36)
    assert together == [closed_loop(Problem(paper, 1.0), law, trials=8, horizon=150, seed=36) for law in laws]


def test_bad_best_costs_arguments_are_refused(paper):
    search = curves(Problem(paper, 1.0), [1.0], ("quadratic",), parameters=5, seed=0)
    for kwargs, message in [
        (dict(estimator="from zero"), "estimator"),
        (dict(policies=("norm_e",)), "no search curve"),
        (dict(policies=("voi",)), "needs a Solution"),
        (dict(policies=("greedy", "greedy")), "distinct"),
    ]:
        with pytest.raises(ValueError, match=message):
            best_costs(Problem(paper, 1.0), search, trials=2, horizon=5, seed=0, **kwargs)


# --- the main job's costs against J* ------------------------------------------------------


PAPER_JOB = json.loads((Path(__file__).parents[1] / "examples" / "paper.json").read_text())


def paper_job(**monte_carlo):
    """The cells of examples/paper.json (closed loop left out), with ``monte_carlo`` overrides."""
    from service.sweepfile import load_spec
    from workers.tasks import cell_values, system_task

    document = json.loads(json.dumps(PAPER_JOB))
    document["closed_loop"] = None
    theta = monte_carlo.pop("theta", None)
    if theta is not None:
        document["theta"] = theta
    document["monte_carlo"].update(monte_carlo)
    spec = load_spec(document)
    settings = spec.settings()
    system = system_task(settings, 0, spec.plants()[0])
    cells = [cell_values(settings, system, t) for t in range(len(settings.thetas))]
    return settings, cells


def check_costs_against_J_star(settings, cells):
    voi = settings.policies.index("voi")
    for theta, values in zip(settings.thetas, cells):
        J, cost, se = values["J_opt"], values["cost"], values["cost_se"]
        assert within(cost[voi], se[voi], J), (theta, cost[voi], J, se[voi])
        others = [p for p in range(len(settings.policies)) if p != voi]
        assert np.all(cost[others] >= J - 3 * se[others]), (theta, cost, J, se)


def test_every_stored_cost_of_a_reduced_paper_job_respects_J_star():
    """voi within 3 se of J*, and no law below J* - 3 se, at 200 x 500 steps per law."""
    settings, cells = paper_job(theta=[0.2, 1.0, 4.0], trials=200, horizon=500, parameters=30)
    check_costs_against_J_star(settings, cells)


@pytest.mark.slow
def test_every_stored_cost_of_the_paper_job_respects_J_star():
    """The same on examples/paper.json itself: the main job's numbers (the same tasks and seeds)."""
    check_costs_against_J_star(*paper_job())


def test_the_sweep_runs_the_papers_protocol_when_asked_and_says_so():
    """Through the tasks: at 3000 x 100 steps the runs from e = 0 put voi below J*, the
    renewal cycles do not; the dataset's methods name the estimator that made ``cost``."""
    from service.coordinator import template_for
    from service.sweepfile import load_spec

    for estimator, low, words in [("runs_from_zero", True, "from e = 0"), ("renewal", False, "renewal cycles")]:
        settings, (values,) = paper_job(theta=[1.0], trials=3000, horizon=100, parameters=20,
                                        policies=["voi", "quadratic"], estimator=estimator)
        cost, se = values["cost"][0], values["cost_se"][0]
        assert (cost < values["J_opt"] - 3 * se) == low, (estimator, cost, values["J_opt"], se)
        assert within(cost, se, values["J_opt"]) == (not low)
        spec = load_spec({**PAPER_JOB, "monte_carlo": {**PAPER_JOB["monte_carlo"], "estimator": estimator}})
        methods = json.loads(template_for(spec, settings).attrs["methods"])
        assert words in methods["cost"]


@pytest.mark.parametrize("period", [1, 2, 7])
def test_periodic_cycle_variance_is_that_of_simulated_cycles(paper, period):
    """Var R of one periodic cycle (behind periodic's cost_std), against 40,000 cycles drawn
    with plain numpy."""
    from workers.monte_carlo.best import _periodic_cycle_variance

    rng = np.random.default_rng(37)
    factor = np.linalg.cholesky(paper.Xi)
    e = rng.standard_normal((40_000, 2)) @ factor.T
    R = np.zeros(len(e))
    for _ in range(period - 1):
        R += np.einsum("bi,ij,bj->b", e, paper.M, e)
        e = e @ paper.plant.A.T + rng.standard_normal(e.shape) @ factor.T
    exact = _periodic_cycle_variance(paper, paper.M, period)
    if period == 1:
        assert exact == 0.0
    else:  # the sample variance of 40,000 cycles is known to about 2-4%
        assert exact == pytest.approx(np.var(R, ddof=1), rel=0.08)
