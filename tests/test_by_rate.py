"""Sweeps by rate (docs/model.md section 11, docs/sweep-file.md): the price that meets each
target rate, found on fresh solves; every law at the same rate; and the sweep through a
real server, its REST reads, the client, the page and the CLI.

The price is checked against a fresh solve at the stored theta (not against the root
finder's own figures), and in 1-D the quadratic and norm laws, which are the optimal
law's family there, against the optimal law's threshold and regulation at the rate.
"""
from __future__ import annotations

import copy
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from server import Server
from service.client import Client, InvalidRequest
from service.sweepfile import SpecError, load_spec
from waiting import allow, sweep_seconds, wait_for
from workers.by_rate import PriceFinder
from workers.channel import GAP_RTOL, RATE_TOL, THETA_RTOL, BudgetSolver
from workers.model import Plant, derive
from workers.problem import Problem
from workers.tasks import rate_cell_values, system_task
from workers.value_iteration import largest_theta, solve

WALK = {"label": "walk", "A": 1, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1}
"""The random walk of the peer's frontier: M = Xi = 1."""

SCALAR = {"label": "scalar", "A": 0.9, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1, "loss": 0.2}
"""A stable scalar on a lossy link."""


def by_rate(rate, systems=(WALK,), *, policies=("voi", "quadratic", "norm_e", "periodic"), trials=40,
            horizon=200, parameters=12, name="by-rate") -> dict:
    return {"name": name, "systems": [dict(system) for system in systems], "rate": rate,
            "monte_carlo": {"policies": list(policies), "trials": trials, "horizon": horizon,
                            "parameters": parameters, "seed": 5},
            "closed_loop": None}


def fresh_rate(problem: Problem, theta: float, options=None) -> float:
    """The optimal law's rate at ``theta`` from a solve of its own (no cache, no bracket)."""
    return float(solve(problem.at(theta), **(options or {})).rate)


def assert_price_meets(problem: Problem, theta: float, target: float) -> None:
    """A fresh solve at ``theta`` meets ``target`` within 1e-6, or ``theta`` sits on a jump
    of the rate across the target: solves THETA_RTOL either side of it bracket the target
    (the cell mixes the two laws there)."""
    rate = fresh_rate(problem, theta)
    if abs(rate - target) <= 1e-6:
        return
    below, above = fresh_rate(problem, theta * (1 - THETA_RTOL)), fresh_rate(problem, theta * (1 + THETA_RTOL))
    assert above <= target <= below, (theta, target, rate, below, above)


# --- the sweep file ---------------------------------------------------------------------


def faults(document) -> list[tuple[str, str]]:
    with pytest.raises(SpecError) as raised:
        load_spec(document)
    return [(fault.location, fault.reason) for fault in raised.value.faults]


@pytest.mark.parametrize("rate, field, reason", [
    ([0.0, 0.1], "rate[0]", "must be in (0, 1]"),
    ([0.1, 1.5], "rate[1]", "must be in (0, 1]"),
    ([0.1, math.nan], "rate[1]", "must be in (0, 1]"),
    ([-0.1], "rate[0]", "must be in (0, 1]"),
    ([0.2, 0.1], "rate[1]", "strictly increasing"),
    ({"start": 0.0, "stop": 0.5, "num": 4}, "rate.start", "> 0"),
    ({"start": 0.1, "stop": 1.5, "num": 4}, "rate.stop", "<= 1"),
    ({"start": 0.1, "stop": math.nan, "num": 4}, "rate.stop", "finite"),
    ([], "rate", "at least 1"),
])
def test_a_bad_rate_is_refused_at_its_field(rate, field, reason):
    found = faults(by_rate(rate))
    assert [location for location, _ in found] == [field], found
    assert reason in found[0][1]


def test_theta_and_rate_together_or_neither_are_refused():
    both = dict(by_rate([0.1]), theta=[1.0])
    assert faults(both) == [("rate", "give theta or rate, not both")]
    neither = by_rate([0.1])
    del neither["rate"]
    assert [location for location, _ in faults(neither)] == ["theta"]


def test_a_rate_range_is_spaced_as_a_theta_range():
    spec = load_spec(by_rate({"start": 0.02, "stop": 0.5, "num": 5, "spacing": "log"}))
    assert spec.axis == "rate"
    np.testing.assert_allclose(spec.thetas, np.geomspace(0.02, 0.5, 5), rtol=1e-12)
    assert spec.settings().by_rate and "rate" in spec.resolved() and "theta" not in spec.resolved()


# --- the price that meets a rate --------------------------------------------------------


@pytest.mark.parametrize("plant, loss", [(Plant(A=1, B=1, C=1, W=1, V=1, Q=1, R=1), 0.0),
                                          (Plant(A=0.9, B=1, C=1, W=1, V=1, Q=1, R=1), 0.2)],
                         ids=["walk", "lossy-scalar"])
def test_the_price_meets_each_target_rate_on_a_fresh_solve(plant, loss):
    """Each target's theta, solved afresh, gives the target rate within 1e-6 (or, at a
    jump of the rate, the two laws at the jump mix to it): a price read off a grid of
    thetas would be off by far more."""
    problem = Problem(derive(plant), 1.0, "one-step", loss)
    finder = PriceFinder(problem)
    targets = (0.02, 0.05, 0.13, 0.4)
    thetas = []
    for target in targets:
        found = finder.solve(target)
        assert abs(found.rates[0] - target) <= RATE_TOL
        if found.weight == 1.0:
            assert abs(fresh_rate(problem, found.theta) - target) <= 1e-6, target
        else:  # a jump: the two ends' rates bracket the target and their mixture meets it
            low, high = finder.solver.price(target)
            r_low, r_high = fresh_rate(problem, low), fresh_rate(problem, high)
            assert r_high <= target <= r_low and found.theta in (low, high)
            assert abs(found.weight * r_low + (1 - found.weight) * r_high - target) <= 1e-6
        thetas.append(found.theta)
    assert np.all(np.diff(thetas) < 0), "a higher rate costs a lower price"


def test_warm_started_targets_take_fewer_solves_than_cold_ones():
    """From the second target on, the root finding starts from the neighbour's bracket and
    a secant guess: fewer solves than a search from theta = 1 for each target alone."""
    problem = Problem(derive(Plant(A=0.9, B=1, C=1, W=1, V=1, Q=1, R=1)), 1.0, "one-step", 0.0)
    targets = (0.03, 0.04, 0.05, 0.06, 0.07)
    warm = PriceFinder(problem)
    warm.solve(0.02)
    first = warm.solves
    cold = 0
    for target in targets:
        warm.solve(target)
        alone = PriceFinder(problem)
        alone.solve(target)
        cold += alone.solves
    assert warm.solves - first <= 0.85 * cold, (warm.solves - first, cold)


# --- every law at the same rate ---------------------------------------------------------


@pytest.fixture(scope="module")
def walk_cells():
    """A 1-D sweep by rate, computed by the task layer: its system and its cells' values."""
    spec = load_spec(by_rate([0.05, 0.2], policies=("voi", "quadratic", "norm_e", "periodic"), trials=200,
                             horizon=1000, parameters=16))
    settings = spec.settings()
    system = system_task(settings, 0, spec.plants()[0])
    finder = PriceFinder(settings.problem(system.model, 0), settings.solver_options)
    return settings, system, [rate_cell_values(settings, system, t, finder) for t in range(2)]


def test_in_1d_quadratic_and_norm_e_are_the_optimal_law_at_the_same_rate(walk_cells):
    """In 1-D the optimal law sends where |e| >= sqrt(eta_low) (M = 1): at the target
    rate, quadratic's threshold is eta_low, norm_e's sqrt(eta_low), their rate the target,
    and their cost and regulation the optimal law's, within the simulation's error."""
    settings, _, cells = walk_cells
    policies = list(settings.policies)
    quadratic, norm_e = policies.index("quadratic"), policies.index("norm_e")
    for target, cell in zip(settings.thetas, cells):
        assert abs(cell["rate_opt"] - target) <= 1e-6
        eta = cell["eta_low"]
        assert cell["param"][quadratic] == pytest.approx(eta, rel=0.03), (target, cell["param"], eta)
        assert cell["param"][norm_e] == pytest.approx(math.sqrt(eta), rel=0.015), (target, cell["param"], eta)
        for p in (quadratic, norm_e):
            assert cell["law_rate"][p] == pytest.approx(target, rel=0.04), (target, cell["law_rate"])
            se = cell["cost_se"][p]
            assert abs(cell["cost"][p] - cell["J_opt"]) <= 4 * se + 2e-3 * cell["J_opt"], (target, cell["cost"])
            assert abs(cell["regulation"][p] - cell["regulation_opt"]) <= 4 * se + 2e-3 * cell["J_opt"]


def test_each_law_is_evaluated_at_the_cells_price(walk_cells):
    """A law's cost is its own regulation plus the cell's price times its own rate; the
    optimal law's too, up to the gap a mixed cell's bracket closes within (GAP_RTOL)."""
    settings, _, cells = walk_cells
    for cell in cells:
        theta = cell["theta"]
        assert cell["J_opt"] == pytest.approx(cell["regulation_opt"] + theta * cell["rate_opt"], rel=GAP_RTOL)
        finite = np.isfinite(cell["cost"])
        np.testing.assert_allclose(cell["cost"][finite],
                                   cell["regulation"][finite] + theta * cell["law_rate"][finite], rtol=1e-9)


def test_periodic_takes_the_period_whose_rate_is_nearest(walk_cells):
    settings, _, cells = walk_cells
    p = list(settings.policies).index("periodic")
    for target, cell in zip(settings.thetas, cells):
        assert cell["param"][p] == round(1 / target)
        assert cell["law_rate"][p] == pytest.approx(1 / round(1 / target))


# --- through a real server, REST, the client, the page ----------------------------------


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("by-rate") / "data") as running:
        yield running


@pytest.fixture(scope="module")
def client(server):
    with Client(server.url) as connected:
        yield connected


TARGETS = [0.05, 0.2]


@pytest.fixture(scope="module")
def swept(client):
    sweep = client.submit(by_rate(TARGETS, (WALK, SCALAR)))
    sweep.wait(progress=False, poll=0.1, timeout=allow(sweep_seconds(8)))
    return sweep


def test_a_sweep_by_rate_meets_every_target_and_keeps_theta_as_a_variable(swept):
    dataset = swept.dataset().load()
    assert dataset["J_opt"].dims == ("system", "rate") and "theta" not in dataset.dims
    assert dataset["theta"].dims == ("system", "rate") and "theta" not in dataset.coords
    np.testing.assert_array_equal(dataset["rate"].values, TARGETS)
    assert bool(dataset["done"].all())
    np.testing.assert_allclose(dataset["rate_opt"].values, [TARGETS, TARGETS], atol=1e-6, rtol=0)
    assert "law_rate" in dataset and dataset["law_rate"].dims == ("system", "rate", "policy")
    # the stored price, solved afresh, meets the target (the scalar's loss included)
    for s, system in enumerate((WALK, SCALAR)):
        plant = Plant(**{name: system[name] for name in "ABCWVQR"})
        problem = Problem(derive(plant), 1.0, "one-step", system.get("loss", 0.0))
        for t, target in enumerate(TARGETS):
            theta = float(dataset["theta"].values[s, t])
            assert_price_meets(problem, theta, target)
    J = dataset["J_opt"].values
    np.testing.assert_allclose(J, dataset["regulation_opt"].values + dataset["theta"].values * dataset["rate_opt"].values,
                               rtol=GAP_RTOL)


def test_selecting_by_rate_in_the_client_and_over_rest(server, swept):
    dataset = swept.dataset().load()
    near = dataset.sel(rate=0.19, method="nearest")
    assert float(near["rate"]) == 0.2
    theta = swept.select("theta", system="scalar", rate=0.19)
    assert theta.dims == () and float(theta) == float(dataset["theta"].sel(system="scalar", rate=0.2))
    cost = swept.select("cost", rate=[0.04, 0.3], policy="quadratic")
    np.testing.assert_array_equal(cost.values, dataset["cost"].sel(policy="quadratic").values)
    answer = httpx.get(f"{server.url}/sweeps/{swept.id}/data/rate_opt", params={"rate": 0.06, "system": "walk"})
    assert answer.status_code == 200, answer.text
    assert answer.json()["values"] == pytest.approx(float(dataset["rate_opt"].sel(system="walk", rate=0.05)))
    refused = httpx.get(f"{server.url}/sweeps/{swept.id}/data/J_opt", params={"rate": "nan"})
    assert refused.status_code == 422 and "query.rate" in refused.text


def test_the_page_shows_each_rate_beside_its_price_and_draws_the_frontier(server, swept):
    page = httpx.get(f"{server.url}/sweeps/{swept.id}/page", follow_redirects=True)
    if page.status_code == 404:
        page = httpx.get(f"{server.url}/ui/sweeps/{swept.id}", follow_redirects=True)
    assert page.status_code == 200, page.text[:500]
    assert 'title="the target attempt rate">rate</th>' in page.text
    assert "frontier" in page.text
    png = httpx.get(f"{server.url}/sweeps/{swept.id}/plots/frontier.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_bad_rate_is_refused_over_rest_at_its_field_and_nothing_is_stored(client):
    before = len(client.sweeps().sweeps) if hasattr(client.sweeps(), "sweeps") else len(list(client.sweeps()))
    for document, field in ((by_rate([0.0, 0.1]), "rate[0]"), (by_rate([0.1, 1.2]), "rate[1]"),
                            (dict(by_rate([0.1]), theta=[1.0]), "rate")):
        with pytest.raises(InvalidRequest) as caught:
            client.submit(document)
        assert caught.value.status == 422 and field in [where for where, _ in caught.value.errors]
    after = len(client.sweeps().sweeps) if hasattr(client.sweeps(), "sweeps") else len(list(client.sweeps()))
    assert after == before


# --- the CLI ----------------------------------------------------------------------------


def test_solve_prints_each_targets_price_and_the_rate_met(tmp_path):
    path = tmp_path / "walk.json"
    path.write_text(json.dumps(by_rate([0.05, 0.2])))
    out = subprocess.run([str(Path(sys.executable).parent / "voi-sweep"), "solve", str(path), "--json", "--quiet"],
                         capture_output=True, text=True, check=True).stdout
    records = json.loads(out)
    assert [record["target_rate"] for record in records] == [0.05, 0.2]
    problem = Problem(derive(Plant(A=1, B=1, C=1, W=1, V=1, Q=1, R=1)), 1.0, "one-step", 0.0)
    for record in records:
        assert abs(record["rate"] - record["target_rate"]) <= RATE_TOL
        assert_price_meets(problem, record["theta"], record["target_rate"])


def test_the_frontier_example_sweeps_two_plants_by_rate_with_and_without_loss():
    document = json.loads((Path(__file__).resolve().parents[1] / "examples" / "frontier.json").read_text())
    spec = load_spec(document)
    assert spec.axis == "rate" and spec.settings().by_rate
    assert spec.thetas[0] == pytest.approx(0.02) and spec.thetas[-1] == pytest.approx(0.5)
    assert sorted(spec.settings().losses) == [0.0, 0.0, 0.2, 0.2]
    assert {n for n, _, _ in spec.sizes} == {1, 2}


# --- a price that would run away -----------------------------------------------------------

def test_a_rate_below_the_one_at_the_largest_price_solved_is_refused_saying_the_lowest_it_can_meet():
    problem = Problem(derive(Plant(A=1.2, B=1, C=1, W=1, V=1, Q=1, R=1)), theta=1.0)
    largest = largest_theta(problem)
    assert largest == pytest.approx(1e5 * np.trace(problem.weight @ problem.model.Xi))
    lowest = solve(problem.at(largest)).rate  # an unstable plant sends at a rate that falls as log theta
    with pytest.raises(ValueError, match=r"^rate: 1e-09 is below (\S+), the attempt rate at the largest") as raised:
        PriceFinder(problem).solve(1e-9)
    assert float(re.search(r"below (\S+),", str(raised.value)).group(1)) == pytest.approx(lowest, rel=1e-3)
    with pytest.raises(ValueError, match=r"^budgets: 1e-09 is below .*ask for at least"):
        BudgetSolver([problem]).solve(1e-9)
    with pytest.raises(ValueError, match=r"^theta: .* times this plant's scale tr\(M Xi\)"):
        solve(problem.at(2 * largest))
    # just under the ceiling a rate is met as any other
    assert PriceFinder(problem).solve(1.01 * lowest).rates[0] == pytest.approx(1.01 * lowest, abs=RATE_TOL)
