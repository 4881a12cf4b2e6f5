"""The units of work: a cell whose value iteration fails is a failed cell."""
import numpy as np

import workers.tasks
from service.coordinator import template_for
from storage import MemoryStore
from systems import one_output_plant, paper_plant
from service.sweepfile import load_spec
from workers.tasks import cells_task, system_task
from workers.value_iteration import GridTooLargeError


def system_entry(plant, label):
    return {"label": label, **{name: np.asarray(getattr(plant, name)).tolist() for name in "ABCWVQR"}}


SPEC = load_spec({
    "name": "vi-failure",
    "systems": [system_entry(paper_plant(), "paper")],
    "theta": [0.5, 1.0],
    "monte_carlo": {"trials": 40, "horizon": 100, "parameters": 10, "seed": 3},
})


def test_a_cell_whose_value_iteration_fails_is_a_failed_cell_and_nothing_of_it_is_stored(monkeypatch):
    """Not a done cell without J*: it fails, names the cause, and stays not done for retry."""
    settings = SPEC.settings()
    system = system_task(settings, 0, SPEC.plants()[0])

    def refuse(*args, **kwargs):
        raise GridTooLargeError("a grid of 4001 x 4001 needs 2 TB")

    monkeypatch.setattr(workers.tasks, "solve", refuse)
    store = MemoryStore()
    store.create(template_for(SPEC, settings))
    outcomes = cells_task(settings, system, [0, 1], store=store)

    assert [o.error for o in outcomes] == ["value iteration: GridTooLargeError: a grid of 4001 x 4001 needs 2 TB"] * 2
    assert not any(o.written for o in outcomes)
    assert not store.done_mask().any()


def test_a_one_output_sensor_is_swept_with_every_law():
    """C = [[1, 1]] on the paper's plant: refused before issue 8, now every cell solves."""
    spec = load_spec({**SPEC.model_dump(mode="json"), "systems": [system_entry(one_output_plant(), "one")],
                      "theta": [1.0]})
    settings = spec.settings()
    system = system_task(settings, 0, spec.plants()[0])
    (outcome,) = cells_task(settings, system, [0])
    assert outcome.error is None
    assert np.isfinite(outcome.values["J_opt"])
    assert np.all(np.isfinite(outcome.values["cost"]))


def test_a_sweep_whose_value_iteration_fails_in_every_cell_fails_saying_how_many_and_why(monkeypatch):
    from dask.distributed import Client, LocalCluster

    from service.coordinator import run

    def refuse(*args, **kwargs):
        raise OverflowError("cannot convert float infinity to integer")

    monkeypatch.setattr(workers.tasks, "solve", refuse)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        store = MemoryStore()
        outcome = run(SPEC, store, client)
    assert (outcome.status, outcome.done, outcome.failed) == ("failed", 0, 2)
    assert outcome.reason == ("2 of 2 cells failed; system paper, theta 0.5: value iteration: OverflowError: "
                              "cannot convert float infinity to integer; system paper, theta 1: value iteration: "
                              "OverflowError: cannot convert float infinity to integer")
    assert not store.done_mask().any()
