"""The read path: REST selections through the store contract on every store, the kept
records and values never stale, a full disk known by its code, the workers' priority.

``SelectionContract`` runs against the in-memory and the Zarr store here, and against a
Zarr store in an S3 bucket in ``test_object_store``.
"""
from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from service.errors import InvalidRequest
from service.jobs import _disk_full
from service.reads import Reads, Records
from service.routes.data import select
from storage.dataset import index_parameters
from storage.memory_store import MemoryStore
from storage.registry import Registry, SweepNotFound
from storage.store import ResultStore
from storage.zarr_store import ZarrStore
from test_storage import full_cell, make_template, tag

# Four systems over two plant parameters: a in {1.1, 1.3} by w in {0.005, 0.02}.
LABELS = ["p0", "p1", "p2", "p3"]
PARAMETERS = {"a": [1.1, 1.1, 1.3, 1.3], "w": [0.005, 0.02, 0.005, 0.02]}
NOT_DONE = (3, 2)  # the one cell never written


def parametric_template() -> xr.Dataset:
    return make_template(labels=LABELS, parameters=PARAMETERS)


def fill(store: ResultStore, status: str = "succeeded") -> ResultStore:
    """Lay out the parametric sweep, write every cell but ``NOT_DONE``, end it."""
    dataset = parametric_template()
    store.create(dataset)
    store.write_cells([(s, t, full_cell(dataset, s, t)) for s in range(4) for t in range(3)
                       if (s, t) != NOT_DONE])
    store.finalize({"status": status})
    return store


class Counting:
    """Counts a store's ``read`` (or other ``method``) calls: what the kept values spare."""

    def __init__(self, store: ResultStore, method: str = "read"):
        self.calls, self.asked = 0, []
        original = getattr(store, method)

        def counted(*args, **kwargs):
            self.calls += 1
            self.asked.append(args)
            return original(*args, **kwargs)

        setattr(store, method, counted)


def selected(store, query, variable="J_opt", reads=None):
    return select(store, reads or Reads(2**20), variable, list(query))


class SelectionContract:
    """What a REST selection gives, on any store. Subclasses define ``new_store``."""

    def new_store(self, tmp_path, name: str = "sweep") -> ResultStore:
        raise NotImplementedError

    @pytest.fixture
    def store(self, tmp_path) -> ResultStore:
        return fill(self.new_store(tmp_path))

    @pytest.fixture
    def expected(self, store) -> xr.Dataset:
        return index_parameters(store.open().load())

    def test_labels_select_and_theta_is_the_nearest(self, store, expected):
        answer = selected(store, [("system", "p1"), ("theta", "0.45"), ("policy", "quadratic")], "cost")
        assert answer.dims == () and answer.coords["theta"] == ((), 0.5)
        assert answer.values == expected.cost.sel(system="p1", theta=0.5, policy="quadratic").item()
        row = selected(store, [("theta", "0.9"), ("theta", "0.2")])
        assert row.dims == ("system", "theta") and row.coords["theta"][1].tolist() == [1.0, 0.1]
        np.testing.assert_array_equal(row.values, expected.J_opt.isel(theta=[2, 0]).values)

    def test_parameters_select_through_the_parameter_index_nearest(self, store, expected):
        answer = selected(store, [("a", "1.28"), ("theta", "0.5")])
        want = expected.J_opt.sel(a=1.3, theta=0.5)
        assert answer.dims == ("system",) and answer.coords["system"][1].tolist() == ["p2", "p3"]
        assert answer.coords["w"][0] == ("system",)
        assert answer.coords["w"][1].tolist() == want.w.values.tolist() == [0.005, 0.02]
        np.testing.assert_array_equal(answer.values, want.values)
        one = selected(store, [("a", "1.12"), ("w", "0.019")])
        assert one.dims == ("theta",) and one.coords["system"] == ((), "p1")
        np.testing.assert_array_equal(one.values, expected.J_opt.sel(a=1.1, w=0.02).values)
        both = selected(store, [("w", "0.001"), ("w", "1")])
        assert both.coords["system"][1].tolist() == LABELS

    def test_a_parameter_and_a_system_intersect(self, store):
        assert selected(store, [("a", "1.3"), ("system", "p3")]).coords["system"][1].tolist() == ["p3"]
        with pytest.raises(InvalidRequest, match="no system of this sweep matches a=1.3") as refused:
            selected(store, [("a", "1.3"), ("system", "p0")])
        assert [field for field, _ in refused.value.errors] == ["query.a"]

    @pytest.mark.parametrize("query, field", [
        ([("system", "nope")], "query.system"), ([("policy", "lqr")], "query.policy"),
        ([("theta", "nan")], "query.theta"), ([("k", "1")], "query.k"),
        ([("a", "x")], "query.a"), ([("colour", "red")], "query.colour")])
    def test_a_bad_query_is_refused_naming_its_key(self, store, query, field):
        with pytest.raises(InvalidRequest) as refused:
            selected(store, query, "cost")
        assert refused.value.errors[0][0] == field

    def test_an_unknown_variable_is_refused_naming_the_path(self, store):
        with pytest.raises(InvalidRequest) as refused:
            selected(store, [], "nope")
        assert refused.value.errors[0][0] == "path.variable"

    def test_kept_values_equal_the_stores_own_selection(self, store, expected):
        queries = [[], [("system", "p2")], [("theta", "1"), ("policy", "voi"), ("policy", "periodic")],
                   [("a", "1.1"), ("k", "2"), ("k", "0")]]
        for variable in ("curve_cost", "J_opt", "cost", "done", "A"):
            for query in queries:
                query = [(k, v) for k, v in query if k in expected[variable].dims or k == "a"]
                kept = selected(store, query, variable)
                fresh = selected(store, query, variable, Reads(0))
                assert kept.dims == fresh.dims
                np.testing.assert_array_equal(kept.values, fresh.values)
                assert kept.coords.keys() == fresh.coords.keys()

    def test_a_cell_not_done_is_nan_while_the_sweep_runs_and_once_it_ended(self, store):
        s, t = NOT_DONE
        assert np.isnan(selected(store, [("system", LABELS[s])]).values[t])
        store.update_attrs({"status": "running"})
        assert np.isnan(selected(store, [("system", LABELS[s])]).values[t])

    # --- the kept values are never stale -----------------------------------------------

    def test_a_succeeded_store_is_read_once_then_from_memory(self, store):
        reads, counting = Reads(2**20), Counting(store)
        for _ in range(3):
            selected(store, [("system", "p0")], "cost", reads)
        assert counting.calls == 1 and reads.kept_bytes == store.open()["cost"].nbytes

    def test_a_store_taken_up_again_is_read_afresh(self, store):
        """A resumed store: its writer sets the status first, then writes."""
        reads = Reads(2**20)
        s, t = NOT_DONE
        assert np.isnan(selected(store, [], reads=reads).values[s, t])
        store.update_attrs({"status": "running"})
        store.write_cell(s, t, full_cell(parametric_template(), s, t))
        assert selected(store, [], reads=reads).values[s, t] == tag(s, t)
        # ended anew, with its time (a bucket's version is the content's ETag: the same
        # attributes again would be the same version)
        store.finalize({"status": "succeeded", "finished": "later"})
        assert selected(store, [], reads=reads).values[s, t] == tag(s, t)

    def test_a_store_taken_up_again_shows_a_cell_that_lands_while_it_runs(self, store):
        """A layout read while the store had succeeded is of that version only: once a
        writer takes the store up again (a retried or resumed sweep), its cells are read
        as they land, the version staying."""
        reads, (s, t) = Reads(2**20), NOT_DONE
        assert np.isnan(selected(store, [], reads=reads).values[s, t])
        store.update_attrs({"status": "running"})
        assert np.isnan(selected(store, [], reads=reads).values[s, t])
        store.write_cell(s, t, full_cell(parametric_template(), s, t))  # the version stays
        assert selected(store, [], reads=reads).values[s, t] == tag(s, t)

    def test_a_running_stores_matrices_are_read_as_before_once_a_cell_landed(self, tmp_path):
        """A variable over system alone (the plant's matrices) is no cell variable: no
        done mask selects it, before or after a cell lands."""
        store = fill(self.new_store(tmp_path), status="running")
        reads, (s, t) = Reads(2**20), NOT_DONE
        matrices = store.open()["A"].values
        np.testing.assert_array_equal(selected(store, [], "A", reads).values, matrices)
        store.write_cell(s, t, full_cell(parametric_template(), s, t))
        np.testing.assert_array_equal(selected(store, [], "A", reads).values, matrices)
        np.testing.assert_array_equal(selected(store, [("system", "p1")], "A", reads).values, matrices[1])

    def test_a_running_stores_cells_are_read_as_they_land(self, store):
        reads = Reads(2**20)
        s, t = NOT_DONE
        store.update_attrs({"status": "running"})
        assert np.isnan(selected(store, [], reads=reads).values[s, t])
        store.write_cell(s, t, full_cell(parametric_template(), s, t))  # the version stays
        assert selected(store, [], reads=reads).values[s, t] == tag(s, t)

    def test_a_running_stores_cells_are_kept_and_only_a_newly_done_cell_is_read(self, tmp_path):
        store = fill(self.new_store(tmp_path), status="running")
        reads, (s, t) = Reads(2**20), NOT_DONE
        assert np.isnan(selected(store, [], "cost", reads).values[s, t]).all()
        counting = Counting(store)
        selected(store, [("system", "p0")], "cost", reads)
        assert counting.calls == 0  # nothing landed since: the kept copy
        store.write_cell(s, t, full_cell(parametric_template(), s, t))
        landed = selected(store, [], "cost", reads)
        assert counting.asked == [("cost", {"system": [s], "theta": [t]})]  # the new cell alone
        assert (landed.values[s, t] == tag(s, t)).all()
        np.testing.assert_array_equal(landed.values, selected(store, [], "cost", Reads(0)).values)

    def test_a_running_stores_done_mask_is_read_once_per_count_of_done_cells(self, tmp_path):
        store = fill(self.new_store(tmp_path), status="running")
        reads, (s, t) = Reads(2**20), NOT_DONE
        masks = Counting(store, "done_mask")
        for variable in ("cost", "J_opt", "cost"):
            assert np.isnan(select(store, reads, variable, [], landed=11).values[s, t]).all()
        assert masks.calls == 1
        store.write_cell(s, t, full_cell(parametric_template(), s, t))
        assert (select(store, reads, "cost", [], landed=12).values[s, t] == tag(s, t)).all()
        assert masks.calls == 2

    def test_kept_values_stay_within_their_bytes(self, store):
        variables = ["cost", "cost_se", "rate", "J_opt", "J_low", "J_high", "curve_cost"]
        sizes = {name: store.open()[name].nbytes for name in variables}
        reads = Reads(8 * max(sizes.values()))
        for name in variables:
            selected(store, [], name, reads)
        assert reads.kept_bytes <= reads.max_bytes
        # one over an eighth of the bound is read each time, never kept
        large = Reads(8 * sizes["cost"] - 1)
        selected(store, [], "cost", large)
        assert large.kept_bytes == 0


class TestMemoryStoreSelection(SelectionContract):
    def new_store(self, tmp_path, name: str = "sweep") -> ResultStore:
        return MemoryStore()


class TestZarrStoreSelection(SelectionContract):
    def new_store(self, tmp_path, name: str = "sweep") -> ResultStore:
        return ZarrStore(tmp_path / f"{name}.zarr")


# --- the kept records ----------------------------------------------------------------------

@pytest.fixture
def registry(tmp_path) -> Registry:
    return Registry(tmp_path / "registry.sqlite")


def ended(registry: Registry, status: str = "cancelled"):
    record = registry.add({"name": "kept"}, total=4)
    registry.set_status(record.id, "running")
    return registry.set_status(record.id, status)


def in_another_process(registry: Registry, code: str) -> None:
    """Run ``code`` with ``registry`` (a Registry on the same file) in a new process."""
    subprocess.run([sys.executable, "-c", "from storage.registry import Registry; "
                    f"registry = Registry({str(registry.path)!r}); {code}"],
                   check=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})


def test_an_ended_record_is_kept_until_another_process_retries_it(registry):
    records, record = Records(registry), ended(registry)
    assert records.get(record.id) is records.get(record.id)  # kept
    in_another_process(registry, f"registry.requeue({str(record.id)!r})")
    assert records.get(record.id).status == "queued"


def test_a_cancelled_sweeps_last_progress_and_errors_are_seen(registry):
    records, record = Records(registry), ended(registry)
    records.get(record.id)
    registry.set_progress(record.id, done=3)
    assert records.get(record.id).progress.done == 3
    registry.add_error(record.id, {"error": "late"})
    assert records.get(record.id).errors == [{"error": "late"}]


def test_a_purged_record_is_not_found_though_it_was_kept(registry):
    records, record = Records(registry), ended(registry, "succeeded")
    records.get(record.id)
    in_another_process(registry, f"registry.delete({str(record.id)!r})")
    with pytest.raises(SweepNotFound):
        records.get(record.id)


def test_a_running_record_is_read_afresh_each_time(registry):
    records = Records(registry)
    record = registry.add({"name": "running"}, total=4)
    registry.set_status(record.id, "running")
    for done in range(3):
        registry.set_progress(record.id, done=done)
        assert records.get(record.id).progress.done == done


# --- a full disk, by its code ----------------------------------------------------------------

def sqlite_full(tmp_path) -> sqlite3.Error:
    """A real SQLITE_FULL: a database that may not grow past its pages."""
    connection = sqlite3.connect(tmp_path / "full.sqlite")
    connection.execute("CREATE TABLE t (x BLOB)")
    connection.execute("PRAGMA max_page_count = 2")
    try:
        connection.execute("INSERT INTO t VALUES (?)", (b"x" * 100_000,))
    except sqlite3.Error as error:
        return error
    finally:
        connection.close()
    raise AssertionError("SQLite took a row over its page limit")


def test_a_full_disk_is_known_by_errno_and_sqlites_code_not_by_words(tmp_path):
    assert _disk_full(OSError(errno.ENOSPC, "whatever it says"))
    assert _disk_full(OSError(errno.EDQUOT, "Disk quota exceeded"))
    assert _disk_full(sqlite_full(tmp_path))
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as cause:
            raise RuntimeError("zarr could not write a chunk") from cause
    except RuntimeError as wrapped:
        assert _disk_full(wrapped)
    assert not _disk_full(OSError(errno.EIO, "No space left on device"))
    assert not _disk_full(sqlite3.OperationalError("database or disk is full"))
    assert not _disk_full(RuntimeError("the disk is full"))


# --- the workers' priority ----------------------------------------------------------------------

def test_embedded_workers_run_at_a_lower_priority_than_the_api():
    from service.cluster import connect
    from service.worker_priority import NICENESS

    client, _ = connect(None, 1)
    try:
        niceness = client.run(os.nice, 0)
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
    assert list(niceness.values()) == [min(19, os.nice(0) + NICENESS)]



# --- the server under the routes -------------------------------------------------------------

def test_uvicorn_serves_on_uvloop_with_httptools():
    """uvicorn[standard], which ``serve`` takes by uvicorn's "auto" loop and HTTP: a
    third less server CPU a request than asyncio's loop and h11."""
    from uvicorn.loops.auto import auto_loop_factory
    from uvicorn.protocols.http.auto import AutoHTTPProtocol

    assert auto_loop_factory().__module__ == "uvloop"
    assert AutoHTTPProtocol.__name__ == "HttpToolsProtocol"
