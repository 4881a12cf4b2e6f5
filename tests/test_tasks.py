"""The units of work: a cell whose value iteration fails keeps its threshold-law results."""
import numpy as np
import pytest

import workers.tasks
from service.coordinator import template_for
from storage import MemoryStore
from systems import one_output_plant, paper_plant
from workers.spec import load_spec
from workers.tasks import cells_task, settings_of, system_task
from workers.value_iteration import GridTooLargeError


def system_entry(plant, label):
    return {"label": label, **{name: np.asarray(getattr(plant, name)).tolist() for name in "ABCWVQR"}}


SPEC = load_spec({
    "name": "vi-failure",
    "systems": [system_entry(paper_plant(), "paper")],
    "theta": [0.5, 1.0],
    "monte_carlo": {"trials": 40, "horizon": 100, "parameters": 10, "seed": 3},
})


def test_a_value_iteration_failure_keeps_the_threshold_laws_and_names_what_it_cost(monkeypatch):
    settings = settings_of(SPEC)
    system = system_task(settings, 0, SPEC.plants()[0])

    def refuse(*args, **kwargs):
        raise GridTooLargeError("points_per_dim: a grid of 4001 x 4001 needs 2 TB")

    monkeypatch.setattr(workers.tasks, "solve", refuse)
    outcomes = cells_task(settings, system, [0, 1])
    store = MemoryStore()
    store.create(template_for(SPEC, settings))
    store.write_system(0, system.values)
    store.write_cells([(o.system, o.theta, o.values) for o in outcomes])
    data = store.open()

    assert [o.error for o in outcomes] == [None, None]
    assert bool(data["done"].all())
    policies = list(settings.policies)
    cost = data["cost"].values[0]  # (theta, policy)
    for p, policy in enumerate(policies):
        if policy == "voi":
            assert np.all(np.isnan(cost[:, p]))
        else:
            assert np.all(np.isfinite(cost[:, p])) and np.all(cost[:, p] > 0)
    assert np.all(np.isnan(data["J_opt"].values))
    for outcome in outcomes:
        assert "GridTooLargeError" in outcome.partial["J_opt"]
        assert "cost[voi]" in outcome.partial and "h" in outcome.partial
        assert not any(key.endswith("[quadratic]") for key in outcome.partial)


def test_a_one_output_sensor_is_swept_with_every_law():
    """C = [[1, 1]] on the paper's plant: refused before issue 8, now every cell solves."""
    spec = load_spec({**SPEC.model_dump(mode="json"), "systems": [system_entry(one_output_plant(), "one")],
                      "theta": [1.0]}) if hasattr(SPEC, "model_dump") else None
    if spec is None:
        pytest.skip("the sweep file model has no model_dump")
    settings = settings_of(spec)
    system = system_task(settings, 0, spec.plants()[0])
    (outcome,) = cells_task(settings, system, [0])
    assert outcome.error is None and outcome.partial is None
    assert np.isfinite(outcome.values["J_opt"])
    assert np.all(np.isfinite(outcome.values["cost"]))


def test_the_coordinator_records_what_a_value_iteration_failure_left_out(monkeypatch):
    from dask.distributed import Client, LocalCluster

    from service.coordinator import run

    def refuse(*args, **kwargs):
        raise GridTooLargeError("points_per_dim: a grid of 4001 x 4001 needs 2 TB")

    monkeypatch.setattr(workers.tasks, "solve", refuse)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        store = MemoryStore()
        outcome = run(SPEC, store, client)
    assert (outcome.status, outcome.done, outcome.failed) == ("succeeded", 2, 0)
    missing = {(error["theta"], error["variable"]) for error in outcome.errors}
    assert {(0.5, "J_opt"), (1.0, "J_opt"), (0.5, "cost[voi]")} <= missing
    assert all("GridTooLargeError" in error["error"] for error in outcome.errors)
    assert bool(store.open()["done"].all())


def test_a_real_sweep_stores_the_threshold_laws_of_a_cell_whose_value_iteration_refuses(tmp_path):
    """No patch: a 99**3 grid (under the sweep's grid-point limit) on a plant with
    A = 3 I needs about 1.4 GB (its output grid covers 3 times the box), which value
    iteration refuses before allocating it (GridTooLargeError, over its 1 GiB). The sweep
    still finishes; every threshold law's cost is stored, and the errors name each
    variable left out."""
    from dask.distributed import Client, LocalCluster

    from service.coordinator import run
    from storage import ZarrStore

    spec = load_spec({
        "name": "refused",
        "systems": [{"label": "three", "A": (3 * np.eye(3)).tolist(), "B": np.eye(3).tolist(),
                     "C": np.eye(3).tolist(), "W": (0.01 * np.eye(3)).tolist(), "V": (0.01 * np.eye(3)).tolist(),
                     "Q": np.eye(3).tolist(), "R": np.eye(3).tolist()}],
        "theta": [0.5, 2.0],
        "value_iteration": {"points_per_dim": 99, "half_width": 1.0},
        "monte_carlo": {"trials": 20, "horizon": 50, "parameters": 5, "seed": 3},
    })
    store = ZarrStore(tmp_path / "sweep.zarr")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        outcome = run(spec, store, client)

    assert (outcome.status, outcome.done, outcome.failed) == ("succeeded", 2, 0)
    recorded = {(error["theta"], error["variable"]) for error in outcome.errors}
    for theta in (0.5, 2.0):
        assert {(theta, name) for name in ("J_opt", "edge_mass", "h", "cost[voi]")} <= recorded
    assert not any(error["variable"].endswith(("[quadratic]", "[greedy]")) for error in outcome.errors)
    assert all("GridTooLargeError" in error["error"] and "99 x 99 x 99" in error["error"]
               for error in outcome.errors)

    data = store.open()
    assert bool(data["done"].all())
    assert np.isnan(data["J_opt"].values).all()
    cost = data["cost"].sel(system="three")
    for policy in data["policy"].values:
        values = cost.sel(policy=policy).values
        assert np.isnan(values).all() if policy == "voi" else np.all(np.isfinite(values) & (values > 0)), policy
