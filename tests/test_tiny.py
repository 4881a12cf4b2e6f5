"""Tiny cells: the Monte Carlo keeps to its budget, both workers get blocks, and a tiny
sweep's values are still right.

The steps are counted where they are drawn: every simulated step of e draws n standard
normals from a stream of ``seeds.generator`` (the renewal cycles and the time domain
alike), so the draws over n are the steps simulated.
"""
from __future__ import annotations

import numpy as np
import pytest
from dask.distributed import Client, LocalCluster, get_task_stream

import service.coordinator
from service.coordinator import run
from service.sweepfile import load_spec
from storage import MemoryStore
from workers.model import Plant, derive
from workers.monte_carlo import best_costs, seeds
from workers.problem import Problem
from workers.value_iteration import Reuse, solve

SCALAR = Plant(A=np.array([[0.9]]), B=np.array([[1.0]]), C=np.array([[1.0]]), W=np.array([[1.0]]),
               V=np.array([[1.0]]), Q=np.array([[1.0]]), R=np.array([[1.0]]))
TRIALS, HORIZON = 20, 50
ASKED = TRIALS * HORIZON
CAP = 1.5  # the budget: at most this many times trials x horizon


class _Counting:
    """A generator that counts the normals it draws."""

    def __init__(self, rng, counter):
        self._rng, self._counter = rng, counter

    def standard_normal(self, size=None, dtype=np.float64, out=None):
        draws = self._rng.standard_normal(size, dtype=dtype, out=out)
        self._counter[0] += np.size(draws)
        return draws

    def __getattr__(self, name):
        return getattr(self._rng, name)


@pytest.fixture
def counted(monkeypatch):
    """A list whose one entry counts the normals drawn from every seeds.generator stream."""
    counter = [0]
    generator = seeds.generator
    monkeypatch.setattr(seeds, "generator", lambda *key: _Counting(generator(*key), counter))
    return counter


@pytest.fixture(scope="module")
def scalar_solutions():
    model = derive(SCALAR)
    thetas = np.array([0.5, 2.0, 5.0])
    return model, thetas, {loss: [solve(Problem(model, float(theta), "one-step", loss)) for theta in thetas]
                           for loss in (0.0, 0.2)}


@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_the_voi_law_simulates_at_most_its_budget_and_its_se_is_that_of_the_steps(scalar_solutions, counted,
                                                                                   loss):
    model, thetas, solutions = scalar_solutions
    for t, theta in enumerate(thetas):
        for seed in range(3):
            counted[0] = 0
            costs = best_costs(Problem(model, thetas[0], loss=loss), None, trials=TRIALS, horizon=HORIZON, seed=seed,
                               policies=("voi",), solutions={t: solutions[loss][t]}, theta_indices=(t,), thetas=thetas)
            simulated = counted[0] / model.n
            # at least what the renewal estimate promises, at most the budget
            assert 1.25 * ASKED <= simulated <= CAP * ASKED, (theta, seed, simulated)
            assert costs.steps[0, t] == simulated
    # the se is honest for that size: 60 estimates of one theta scatter as their se says
    costs = [best_costs(Problem(model, thetas[0], loss=loss), None, trials=TRIALS, horizon=HORIZON, seed=seed,
                        policies=("voi",), solutions={1: solutions[loss][1]}, theta_indices=(1,), thetas=thetas)
             for seed in range(60)]
    values = np.array([c.cost[0, 1] for c in costs])
    se = np.array([c.cost_se[0, 1] for c in costs])
    assert 0.7 <= np.std(values, ddof=1) / np.sqrt(np.mean(se**2)) <= 1.4
    # of the size the budget asks (a renewal se of 16,384 cycles is 8 times smaller here):
    # about that of trials x horizon steps of runs from e = 0
    time_domain = [best_costs(Problem(model, thetas[0], loss=loss), None, trials=TRIALS, horizon=HORIZON, seed=seed,
                              policies=("voi",), solutions={1: solutions[loss][1]}, theta_indices=(1,),
                              thetas=thetas, estimator="runs_from_zero").cost_se[0, 1]
                   for seed in range(5)]
    assert 0.6 <= np.mean(se) / np.mean(time_domain) <= 1.2, (np.mean(se), time_domain)


@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_the_threshold_laws_and_the_time_domain_simulate_at_most_their_budget(counted, loss):
    model = derive(SCALAR)
    thetas = np.array([0.5, 1.0, 2.0, 5.0])
    counted[0] = 0
    costs = best_costs(Problem(model, thetas[0], loss=loss), None, trials=TRIALS, horizon=HORIZON, seed=3,
                       policies=("greedy",), thetas=thetas)
    # each threshold's cycles within its budget, and one batch for all: an excursion
    # serves every threshold, so the batch simulates no more than their steps together
    assert np.all(costs.steps >= 1.25 * ASKED) and np.all(costs.steps <= CAP * ASKED), costs.steps
    assert counted[0] / model.n <= costs.steps.sum(), (counted[0], costs.steps)
    counted[0] = 0
    costs = best_costs(Problem(model, thetas[0], loss=loss), None, trials=TRIALS, horizon=HORIZON, seed=3,
                       policies=("greedy",), thetas=thetas, estimator="runs_from_zero")
    assert counted[0] / model.n == thetas.size * ASKED
    assert np.all(costs.steps == ASKED)


TINY = {
    "name": "tiny",
    "systems": [{"label": "scalar", "A": [[0.9]], "B": [[1]], "C": [[1]], "W": [[1]], "V": [[1]], "Q": [[1]],
                 "R": [[1]]}],
    "monte_carlo": {"policies": ["voi"], "trials": 10, "horizon": 20, "seed": 5},
}


@pytest.fixture(scope="module")
def two_workers():
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_a_400_cell_sweep_runs_blocks_on_both_workers(two_workers):
    spec = load_spec({**TINY, "theta": {"start": 0.1, "stop": 10, "num": 400},
                      "monte_carlo": {**TINY["monte_carlo"], "trials": 1, "horizon": 1}})
    assert service.coordinator.CELLS_PER_TASK is None
    with get_task_stream(two_workers) as stream:
        outcome = run(spec, MemoryStore(), two_workers)
    assert outcome.status == "succeeded" and outcome.done == 400
    blocks = [task for task in stream.data if task["key"].startswith("cells-")]
    assert len(blocks) >= 4
    assert len({task["worker"] for task in blocks}) == 2


def test_a_tiny_sweep_is_still_right(two_workers):
    spec = load_spec({**TINY, "theta": {"start": 0.1, "stop": 10, "num": 40}})
    store = MemoryStore()
    assert run(spec, store, two_workers).status == "succeeded"
    dataset = store.open()
    model = derive(SCALAR)
    J = dataset.J_opt.values[0]
    tol = spec.settings().tol
    for t, theta in enumerate(spec.thetas):
        single = solve(Problem(model, float(theta)), **spec.settings().solver_options)
        assert abs(J[t] - single.J) <= tol, (theta, J[t], single.J)
    z = (dataset.cost.values[0, :, 0] - J) / dataset.cost_se.values[0, :, 0]
    assert abs(np.mean(z)) <= 0.5, z
    assert 0.6 <= np.std(z, ddof=1) <= 1.5, z


# --- a small solve: a block's solves share a Reuse ----------------------------------------------

FIXED = dict(points_per_dim=41, half_width=6.0)  # one grid for every theta


def _solves(model, thetas, reuse=None, loss=0.0, **options):
    return [solve(Problem(model, float(theta), "one-step", loss), reuse=reuse, **options) for theta in thetas]


@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_solves_sharing_a_reuse_give_the_single_solves_on_the_same_grids(loss):
    model, thetas = derive(SCALAR), np.linspace(0.1, 10, 12)
    cold, shared = _solves(model, thetas, loss=loss), _solves(model, thetas, Reuse(), loss=loss)
    for single, reused in zip(cold, shared):  # each theta its own box: no warm start, the same solve
        assert reused.points_per_dim == single.points_per_dim and reused.box == single.box
        assert reused.iterations == single.iterations
        for name in ("J", "J_low", "J_high", "rate", "eta_low", "eta_high"):  # measured 0 to 2e-16
            assert abs(getattr(reused, name) - getattr(single, name)) <= 1e-12, name


def test_on_one_grid_the_solves_share_the_operator_and_start_warm():
    model, thetas = derive(SCALAR), np.linspace(0.1, 10, 12)
    reuse = Reuse()
    cold, shared = _solves(model, thetas, **FIXED), _solves(model, thetas, reuse, **FIXED)
    assert len({id(s._operator) for s in shared}) == 1
    assert len({id(s._operator) for s in cold}) == len(thetas)
    # warm from the neighbouring theta: 16% fewer iterations (measured 601 against 719 over 40 thetas)
    assert sum(s.iterations for s in shared[1:]) < sum(s.iterations for s in cold[1:])
    for single, reused in zip(cold, shared):
        assert abs(reused.J - single.J) <= single.tol


def test_a_warm_start_never_crosses_systems():
    # the same noise, so the same grid (where a warm start would be taken), another cost
    other = Plant(A=SCALAR.A, B=SCALAR.B, C=SCALAR.C, W=SCALAR.W, V=SCALAR.V, Q=np.array([[3.0]]), R=SCALAR.R)
    first, second = derive(SCALAR), derive(other)
    reuse = Reuse()
    _solves(first, [1.0, 2.0], reuse, **FIXED)
    after = _solves(second, [2.0], reuse, **FIXED)[0]
    single = solve(Problem(second, 2.0), **FIXED)
    assert after.iterations == single.iterations
    assert after.J == single.J and after.rate == single.rate


# --- a small sweep starts fast ----------------------------------------------------------------

WATCHED_RUN = """
import json, os, sys
import service.cluster as cluster
import service.coordinator as coordinator
import service.cli

real_connect, real_schedule, seen = cluster.connect, coordinator._Schedule.run, {}


def connect(*args, **kwargs):  # the run's own cluster: its workers' niceness
    client, owned = real_connect(*args, **kwargs)
    seen["niceness"] = sorted(client.run(os.nice, 0).values())
    return client, owned


def schedule(self, todo):  # what the workers imported to compute the cells
    real_schedule(self, todo)
    seen["signal"] = sorted(self.client.run(lambda: "scipy.signal" in sys.modules).values())


cluster.connect, coordinator._Schedule.run = connect, schedule
status = service.cli.main(sys.argv[1:])
print(json.dumps({"niceness": seen["niceness"], "own": os.nice(0), "signal": seen["signal"]}))
sys.exit(status)
"""


def test_the_clis_run_computes_on_workers_at_normal_priority_without_scipy_signal(tmp_path):
    """``voi-sweep run`` has no API to yield the cores to, and a scalar cell never needs
    scipy.signal (most of a worker's first import of the cells' code)."""
    import json
    import os
    import subprocess
    import sys

    from waiting import START_SECONDS, allow, sweep_seconds

    path = tmp_path / "tiny.json"
    path.write_text(json.dumps({**TINY, "theta": [0.5, 2.0, 5.0]}))
    result = subprocess.run([sys.executable, "-c", WATCHED_RUN, "run", str(path), "--out", str(tmp_path / "out"),
                             "--workers", "2", "--quiet"], capture_output=True, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            timeout=allow(START_SECONDS + sweep_seconds(3)))
    assert result.returncode == 0, result.stderr
    seen = json.loads(result.stdout.splitlines()[-1])
    assert seen["niceness"] == [seen["own"]] * 2
    assert seen["signal"] == [False, False]
    assert all((tmp_path / "out" / f"tiny-{kind}.png").exists() for kind in ("value", "costs"))
