"""Result stores: one round-trip suite for every store, plus what only Zarr promises.

As in xarray's tests/test_backends.py, ``StoreContract`` holds the tests and each
subclass supplies a store; a test that passes for one store must pass for all.
"""
from __future__ import annotations

import json
import multiprocessing
import re
import threading
import time
import warnings

import numpy as np
import pytest
import xarray as xr
import zarr

from storage.dataset import SIZES, cell_variables, grid_dims, template, unpadded
from storage.names import CHANNEL_DIMS, JOINT_DIMS
from storage.memory_store import MemoryStore
from storage.store import ResultStore, StoreError
from storage.zarr_store import ZarrStore
from waiting import START_SECONDS, allow, wait_for

LABELS = ["paper", "fast"]
THETAS = [0.1, 0.5, 1.0]
POLICIES = ["voi", "quadratic", "periodic"]
GRID = 5
CURVE = 4
BLOCK = 2  # theta values per chunk: blocks {0, 1} and {2} of each system


def make_template(**overrides) -> xr.Dataset:
    arguments = dict(labels=LABELS, thetas=THETAS, policies=POLICIES, n=2, grid_points=GRID,
                     curve_points=CURVE, matrix_size=2, theta_chunk=BLOCK,
                     attrs={"sweep": '{"name": "test"}'})
    arguments.update(overrides)
    return template(**arguments)


CHANNEL = {"budgets": [0.5, 1.0, 1.5], "slots": [1, 2], "policies": ["voi_index", "largest_error", "round_robin"]}
CHANNEL_VALUES = ("channel_theta", "channel_regulation", "channel_rate", "channel_loop_regulation",
                  "channel_bound", "channel_cost", "channel_cost_se", "channel_rates")


def channel_values() -> dict:
    """Channel values of CHANNEL that say where they belong: 100 m + policy index (+ 0.1
    system) per slot count m, 7 R (+ system) per budget R."""
    budgets, slots = np.array(CHANNEL["budgets"]), np.array(CHANNEL["slots"])
    per_slot = 100.0 * slots[:, None] + np.arange(3)[None, :]
    per_budget = 7 * budgets[:, None] + np.arange(2)[None, :]
    return {
        "channel_theta": 7 * budgets, "channel_regulation": -budgets,
        "channel_rate": per_budget, "channel_loop_regulation": -per_budget,
        "channel_bound": 100.0 * slots, "channel_cost": per_slot, "channel_cost_se": per_slot / 1000,
        "channel_rates": per_slot[:, :, None] + 0.1 * np.arange(2)[None, None, :],
    }


def tag(system_index: int, theta_index: int) -> float:
    """A value that says which cell it belongs to."""
    return 10.0 * system_index + theta_index + 1


def full_cell(dataset: xr.Dataset, system_index: int, theta_index: int) -> dict:
    """Every cell variable, every element equal to the cell's tag (True for flags)."""
    values = {}
    for name in cell_variables(dataset):
        variable = dataset[name]
        fill = True if variable.dtype == bool else tag(system_index, theta_index)
        values[name] = np.full(variable.shape[2:], fill, dtype=variable.dtype)
    return values


def assert_cell_is_fill(dataset: xr.Dataset, system_index: int, theta_index: int) -> None:
    cell = dataset.isel(system=system_index, theta=theta_index)
    assert not bool(cell["done"])
    for name in cell_variables(dataset):
        values = cell[name].values
        if values.dtype == bool:
            assert not values.any(), name
        else:
            assert np.isnan(values).all(), name


def assert_cell_is_tagged(dataset: xr.Dataset, system_index: int, theta_index: int) -> None:
    cell = dataset.isel(system=system_index, theta=theta_index)
    assert bool(cell["done"])
    for name in cell_variables(dataset):
        values = cell[name].values
        expected = True if values.dtype == bool else tag(system_index, theta_index)
        assert (values == expected).all(), name


class StoreContract:
    """What every ``ResultStore`` promises. Subclasses define ``new_store``."""

    def new_store(self, tmp_path, name: str = "sweep") -> ResultStore:
        raise NotImplementedError

    @pytest.fixture
    def empty(self, tmp_path) -> ResultStore:
        return self.new_store(tmp_path)

    @pytest.fixture
    def store(self, empty) -> ResultStore:
        empty.create(make_template())
        return empty

    # --- the template -------------------------------------------------------------------

    def test_new_store_holds_exactly_the_template(self, store):
        xr.testing.assert_identical(store.open().load(), make_template())

    def test_new_store_has_no_cell_done(self, store):
        assert store.done_mask().shape == (2, 3)
        assert not store.done_mask().any()

    def test_creating_twice_is_refused(self, store):
        with pytest.raises(FileExistsError):
            store.create(make_template())

    def test_writing_before_create_is_refused(self, empty):
        assert not empty.exists()
        with pytest.raises(FileNotFoundError):
            empty.write_cell(0, 0, {"J_opt": 1.0})

    def test_exists_after_create(self, store):
        assert store.exists()

    # --- cells ----------------------------------------------------------------------------

    def test_written_cell_reads_back_exactly(self, store):
        template_ = make_template()
        store.write_cell(1, 2, full_cell(template_, 1, 2))
        assert_cell_is_tagged(store.open().load(), 1, 2)

    def test_other_cells_keep_their_fill_values(self, store):
        store.write_cell(1, 2, full_cell(make_template(), 1, 2))
        opened = store.open().load()
        for i in range(2):
            for j in range(3):
                if (i, j) != (1, 2):
                    assert_cell_is_fill(opened, i, j)

    def test_done_mask_marks_exactly_the_written_cells(self, store):
        store.write_cell(0, 1, {"J_opt": 1.0})
        store.write_cell(1, 0, {"J_opt": 2.0})
        np.testing.assert_array_equal(store.done_mask(), [[False, True, False],
                                                          [True, False, False]])

    def test_variables_left_out_stay_at_their_fill_value(self, store):
        store.write_cell(0, 0, {"J_opt": 1.25, "cost": [1.0, 2.0, 3.0]})
        cell = store.open().load().isel(system=0, theta=0)
        assert float(cell["J_opt"]) == 1.25
        np.testing.assert_array_equal(cell["cost"], [1.0, 2.0, 3.0])
        assert np.isnan(cell["cl_psi"]).all() and np.isnan(cell["h"]).all()
        assert not bool(cell["vi_converged"])

    def test_short_grid_is_padded_with_nan(self, store):
        h = np.arange(9.0).reshape(3, 3)
        store.write_cell(0, 2, {"h": h, "grid_e0": [-1.0, 0.0, 1.0]})
        cell = store.open().load().isel(system=0, theta=2)
        np.testing.assert_array_equal(cell["h"].values[:3, :3], h)
        assert np.isnan(cell["h"].values[3:, :]).all() and np.isnan(cell["h"].values[:, 3:]).all()
        np.testing.assert_array_equal(cell["grid_e0"].values[:3], [-1.0, 0.0, 1.0])
        assert np.isnan(cell["grid_e0"].values[3:]).all()

    def test_short_curve_is_padded_with_nan(self, store):
        store.write_cell(0, 0, {"curve_cost": np.ones((3, 2))})
        curve = store.open().load()["curve_cost"].isel(system=0, theta=0).values
        assert (curve[:, :2] == 1).all() and np.isnan(curve[:, 2:]).all()

    def test_grid_longer_than_the_dataset_is_refused_and_nothing_written(self, store):
        with pytest.raises(StoreError, match=r"h: 7 values along g0, the dataset holds 5 "
                                             r"\(resample the cell's grid first\)"):
            store.write_cell(0, 0, {"J_opt": 1.0, "h": np.zeros((7, 7))})
        assert not store.done_mask().any()
        assert np.isnan(store.open().load()["J_opt"]).all()

    def test_policy_count_must_match(self, store):
        with pytest.raises(StoreError, match="cost: 2 values along policy, the dataset holds 3"):
            store.write_cell(0, 0, {"cost": [1.0, 2.0]})

    def test_wrong_number_of_dims_is_refused(self, store):
        with pytest.raises(StoreError, match=r"h: expected dims \('g0', 'g1'\)"):
            store.write_cell(0, 0, {"h": np.zeros(5)})

    def test_unknown_variable_is_refused(self, store):
        with pytest.raises(StoreError, match="J_best: not a cell variable"):
            store.write_cell(0, 0, {"J_best": 1.0})

    def test_a_store_laid_out_before_a_later_variable_takes_cells_without_it(self, empty):
        """A store of an earlier version has no vi_resolved: its cells are written (and a
        sweep on it resumes) without it, the rest as given."""
        empty.create(make_template().drop_vars("vi_resolved"))
        empty.write_cell(0, 1, {"J_opt": 2.5, "vi_resolved": True})
        data = empty.open().load()
        assert "vi_resolved" not in data
        assert float(data["J_opt"][0, 1]) == 2.5 and bool(data["done"][0, 1])

    def test_done_cannot_be_written_by_the_caller(self, store):
        with pytest.raises(StoreError, match="done: set by the store"):
            store.write_cell(0, 0, {"done": True})

    def test_per_system_variable_is_refused_in_a_cell(self, store):
        with pytest.raises(StoreError, match="A: not a cell variable"):
            store.write_cell(0, 0, {"A": np.eye(2)})

    @pytest.mark.parametrize("index", [(2, 0), (0, 3), (-1, 0)])
    def test_index_outside_the_dataset_is_refused(self, store, index):
        with pytest.raises(StoreError, match="outside"):
            store.write_cell(*index, {"J_opt": 1.0})

    def test_cell_values_may_be_a_dataset(self, store):
        cell = xr.Dataset({
            "J_opt": ((), 3.5),
            "cost": (("policy",), [1.0, 2.0, 3.0]),
            "h": (("g1", "g0"), np.arange(25.0).reshape(5, 5)),  # transposed on purpose
        })
        store.write_cell(1, 1, cell)
        stored = store.open().load().isel(system=1, theta=1)
        assert float(stored["J_opt"]) == 3.5
        np.testing.assert_array_equal(stored["h"].values, np.arange(25.0).reshape(5, 5).T)

    def test_writing_part_of_a_block_keeps_its_cells_written_before_bit_for_bit(self, store):
        template_ = make_template()
        store.write_cell(0, 0, full_cell(template_, 0, 0))
        before = store.open().load().isel(system=0, theta=0)
        store.write_cell(0, 1, full_cell(template_, 0, 1))  # the other cell of block {0, 1}
        after = store.open().load()
        xr.testing.assert_identical(after.isel(system=0, theta=0), before)
        assert_cell_is_tagged(after, 0, 1)

    def test_cells_scattered_in_a_block_are_written_around_the_cells_done_before(self, tmp_path):
        # a resumed block: cells 0 and 2 done earlier, 1 and 3 written in one call
        wide = make_template(thetas=[0.1, 0.2, 0.3, 0.4, 0.5], theta_chunk=4)
        store = self.new_store(tmp_path)
        store.create(wide)
        store.write_cells([(1, j, full_cell(wide, 1, j)) for j in (0, 2)])
        store.write_cells([(1, j, full_cell(wide, 1, j)) for j in (1, 3)])
        opened = store.open().load()
        for j in range(4):
            assert_cell_is_tagged(opened, 1, j)
        assert_cell_is_fill(opened, 1, 4)
        np.testing.assert_array_equal(store.done_mask()[1], [True] * 4 + [False])

    def test_theta_chunk_is_the_templates(self, tmp_path):
        store = self.new_store(tmp_path)
        store.create(make_template(thetas=np.linspace(0.1, 1, 7), theta_chunk=3))
        assert store.theta_chunk() == 3

    def test_rewriting_a_cell_replaces_its_values(self, store):
        store.write_cell(0, 0, {"J_opt": 1.0, "J_low": 0.5})
        store.write_cell(0, 0, {"J_opt": 2.0, "J_low": 1.5})
        cell = store.open().load().isel(system=0, theta=0)
        assert (float(cell["J_opt"]), float(cell["J_low"])) == (2.0, 1.5)

    def test_write_cells_equals_one_write_per_cell(self, tmp_path):
        template_ = make_template()
        cells = [(i, j, full_cell(template_, i, j)) for i, j in [(0, 0), (1, 2), (0, 2)]]
        batched, single = self.new_store(tmp_path, "a"), self.new_store(tmp_path, "b")
        batched.create(template_)
        single.create(template_)
        batched.write_cells(cells)
        for cell in cells:
            single.write_cell(*cell)
        xr.testing.assert_identical(batched.open().load(), single.open().load())

    def test_done_is_written_after_all_data(self, store):
        order = []
        write_chunks = store._write_chunks

        def recording(writes):
            order.append({name for name, _, _ in writes})
            write_chunks(writes)

        store._write_chunks = recording
        store.write_cells([(0, 0, full_cell(make_template(), 0, 0)),
                           (1, 1, full_cell(make_template(), 1, 1))])
        assert order[-1] == {"done"}
        assert all("done" not in names for names in order[:-1])
        assert set().union(*order[:-1]) == set(cell_variables(make_template()))

    def test_cells_finished_after_open_are_not_seen_in_that_dataset(self, store):
        opened = store.open()
        store.write_cell(0, 0, full_cell(make_template(), 0, 0))
        assert_cell_is_fill(opened.load(), 0, 0)
        assert_cell_is_tagged(store.open().load(), 0, 0)

    # --- read: one variable, only what is selected ---------------------------------------

    def test_read_equals_the_same_selection_of_open(self, store):
        store.write_cell(1, 2, full_cell(make_template(), 1, 2))
        store.write_cell(0, 0, {"J_opt": 1.5})
        opened = store.open().load()
        for name, indexers in (("J_opt", {}), ("cost", {"system": 1, "theta": 2}),
                               ("h", {"system": 1, "theta": [0, 2], "g0": 3}),
                               ("done", {"theta": 0}), ("theta", {"theta": [1, 2]})):
            xr.testing.assert_identical(store.read(name, indexers), opened[name].isel(indexers))

    def test_read_masks_a_cell_whose_data_landed_before_its_done_flag(self, store):
        # a writer between its data chunks and its done chunk
        prepared = store._schema().prepare_cell(0, 1, {"J_opt": 7.0})
        store._write_chunks([(name, (0, 1), array) for name, array in prepared.items()])
        assert np.isnan(store.read("J_opt", {"system": 0, "theta": 1}).values)
        assert np.isnan(store.read("J_opt").values).all()

    def test_read_of_a_succeeded_store_gives_its_values(self, store):
        store.write_cells([(i, j, {"J_opt": tag(i, j)}) for i in range(2) for j in range(3)])
        store.finalize({"status": "succeeded"})
        np.testing.assert_array_equal(store.read("J_opt", {"theta": 1}).values, [2.0, 12.0])

    def test_threads_writing_different_cells_lose_nothing(self, store):
        template_ = make_template()
        threads = [
            threading.Thread(target=store.write_cell, args=(i, j, full_cell(template_, i, j)))
            for i in range(2) for j in range(3)
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        opened = store.open().load()
        for i in range(2):
            for j in range(3):
                assert_cell_is_tagged(opened, i, j)

    # --- systems and attributes -----------------------------------------------------------

    def test_system_matrices_round_trip_padded_to_row_and_col(self, store):
        store.write_system(1, {"A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "base": 0.25})
        system = store.open().load().isel(system=1)
        np.testing.assert_array_equal(system["A"], [[1.3, 0], [0, -1.1]])
        np.testing.assert_array_equal(system["B"].values[:, 0], [0.1, 0.1])
        assert np.isnan(system["B"].values[:, 1]).all()
        assert float(system["base"]) == 0.25
        assert np.isnan(store.open().load()["base"].isel(system=0))

    # --- systems of different sizes ---------------------------------------------------------

    @pytest.fixture
    def mixed(self, empty) -> ResultStore:
        """System 0 scalar, system 1 with two states, on a 5 x 7 grid."""
        empty.create(make_template(grid_points=[5, 7], sizes=[(1, 1, 1), (2, 1, 2)]))
        return empty

    def test_a_smaller_systems_grid_function_sits_at_the_middle_of_the_dims_it_lacks(self, mixed):
        h = np.arange(1.0, 5.0)  # 4 of the 5 points of g0
        mixed.write_cell(0, 1, {"h": h, "grid_e0": [-1.0, -0.5, 0.5, 1.0]})
        cell = mixed.open().load().isel(system=0, theta=1)
        assert cell["h"].dims == ("g0", "g1")
        np.testing.assert_array_equal(cell["h"].values[:4, 3], h)  # 7 // 2 = 3
        rest = np.ones((5, 7), dtype=bool)
        rest[:4, 3] = False
        assert np.isnan(cell["h"].values[rest]).all()
        assert np.isnan(cell["grid_e1"].values).all()
        assert bool(cell["done"])

    def test_a_smaller_system_is_refused_a_grid_function_of_the_larger_size(self, mixed):
        with pytest.raises(StoreError, match=r"h: expected dims \('g0',\)"):
            mixed.write_cell(0, 0, {"h": np.zeros((5, 7))})
        with pytest.raises(StoreError, match="grid_e1: system 0 has n = 1, no axis 1"):
            mixed.write_cell(0, 0, {"grid_e1": np.zeros(7)})
        mixed.write_cell(1, 0, {"h": np.ones((5, 7)), "grid_e1": np.zeros(7)})  # the larger as before
        assert (mixed.open().load()["h"].isel(system=1, theta=0).values == 1).all()

    def test_each_systems_sizes_are_coordinates_along_system(self, mixed):
        opened = mixed.open()
        assert [opened[name].values.tolist() for name in SIZES] == [[1, 2], [1, 1], [1, 2]]
        assert all(opened[name].dims == ("system",) and opened[name].dtype == np.int64 for name in SIZES)

    def test_cell_variable_is_refused_as_a_system_variable(self, store):
        with pytest.raises(StoreError, match="J_opt: not a per-system variable"):
            store.write_system(0, {"J_opt": 1.0})

    def test_template_attributes_are_kept(self, store):
        assert store.open().attrs["sweep"] == '{"name": "test"}'

    def test_its_keys_hold_the_dataset_with_consolidated_metadata(self, store):
        metadata = json.loads(store.read_key("zarr.json"))
        assert set(store.open().variables) <= set(metadata["consolidated_metadata"]["metadata"])
        assert json.loads(store.read_key("J_opt/zarr.json"))["dimension_names"] == ["system", "theta"]
        for key in ("../zarr.json", "", "J_opt//zarr.json", ".hidden", "J_opt/../zarr.json", "nope"):
            with pytest.raises(KeyError):
                store.read_key(key)

    def test_its_version_changes_with_its_attributes_not_with_its_cells(self, store):
        version = store.version()
        store.write_cell(0, 0, full_cell(make_template(), 0, 0))
        assert store.version() == version
        store.update_attrs({"status": "running"})
        running = store.version()
        store.finalize({"status": "succeeded"})
        assert len({version, running, store.version()}) == 3

    def test_finalize_records_attributes(self, store):
        store.finalize({"finished_at": "2026-01-01T00:00:00+00:00", "version": "0.1.0"})
        attrs = store.open().attrs
        assert attrs["finished_at"] == "2026-01-01T00:00:00+00:00"
        assert attrs["sweep"] == '{"name": "test"}'


    # --- the channel --------------------------------------------------------------------

    def test_a_channel_reads_back_under_its_own_slots_budgets_and_schedulers(self, empty):
        empty.create(make_template(channel=CHANNEL))
        empty.write_channel(channel_values())
        for opened in (empty.open().load(), xr.Dataset({name: empty.read(name) for name in CHANNEL_VALUES})):
            # every value says where it belongs: a value under the wrong coordinate shows
            for m in CHANNEL["slots"]:
                assert float(opened["channel_bound"].sel(slots=m)) == 100 * m
                for policy in CHANNEL["policies"]:
                    assert float(opened["channel_cost"].sel(slots=m, channel_policy=policy)) == \
                        100 * m + CHANNEL["policies"].index(policy)
                    np.testing.assert_array_equal(
                        opened["channel_rates"].sel(slots=m, channel_policy=policy, system=LABELS).values,
                        [100 * m + CHANNEL["policies"].index(policy) + 0.1 * s for s in range(2)])
            np.testing.assert_array_equal(opened["channel_theta"].sel(budget=1.5).values, 1.5 * 7)
            np.testing.assert_array_equal(opened["channel_rate"].sel(budget=0.5, system="fast"), 0.5 * 7 + 1)
        assert empty.channel_done()
        assert bool(empty.open()["channel_done"])

    def test_a_channel_not_yet_written_reads_as_fill_and_not_done(self, empty):
        empty.create(make_template(channel=CHANNEL))
        assert not empty.channel_done()
        assert np.isnan(empty.open()["channel_cost"].values).all()
        assert np.isnan(empty.read("channel_bound").values).all()

    def test_channel_values_without_their_flag_are_not_shown(self, empty):
        # a writer stopped between the values and the flag
        empty.create(make_template(channel=CHANNEL))
        empty._write_chunks([(name, (), array) for name, array in channel_values().items()])
        assert not empty.channel_done()
        assert np.isnan(empty.read("channel_cost").values).all()

    @pytest.mark.parametrize("change, reason", [
        (lambda values: values.pop("channel_bound"), "channel_bound: missing"),
        (lambda values: values.update(channel_cost=np.zeros((3, 2))), "channel_cost: expected shape (2, 3)"),
        (lambda values: values.update(J_opt=np.zeros(3)), "J_opt: not a channel variable"),
    ])
    def test_a_channel_write_that_is_not_whole_is_refused_and_writes_nothing(self, empty, change, reason):
        empty.create(make_template(channel=CHANNEL))
        values = channel_values()
        change(values)
        with pytest.raises(StoreError, match=re.escape(reason)):
            empty.write_channel(values)
        assert not empty.channel_done()
        assert np.isnan(empty.open()["channel_theta"].values).all()

    def test_a_joint_channel_keeps_its_law_as_int8_on_its_plane(self, empty):
        empty.create(make_template(channel={**CHANNEL, "joint": True}))
        unwritten = empty.open()
        assert unwritten["channel_joint_law"].dims == JOINT_DIMS
        # its fill value -1 (an int8 has no NaN), or hidden as NaN until channel_done
        unset = unwritten["channel_joint_law"].values
        assert np.all((unset == -1) | np.isnan(unset.astype(float)))
        plane = np.linspace(-6, 6, 121)
        law = np.add.outer(np.arange(121) % 3, np.zeros(121, dtype=int)).astype(np.int8)
        law[0, 1] = 2  # not symmetric: a transposed write would show
        switch = np.add.outer(plane, -2 * plane)
        values = {**channel_values(), "channel_joint": 1.0, "channel_joint_cost": 1.1, "channel_joint_se": 0.1,
                  "channel_joint_law": law, "channel_joint_voi_switch": switch}
        for wrong in (law.astype(float), np.full_like(law, 0, dtype=np.int64) + 300):
            with pytest.raises(StoreError, match="channel_joint_law: expected integers in -128..127"):
                empty.write_channel({**values, "channel_joint_law": wrong})
        assert not empty.channel_done()
        empty.write_channel(values)
        opened = empty.open()
        assert opened["channel_joint_law"].dtype == np.int8
        np.testing.assert_array_equal(opened["channel_joint_law"].values, law)
        np.testing.assert_array_equal(opened["channel_joint_voi_switch"].values, switch)
        for dim in JOINT_DIMS:
            np.testing.assert_array_equal(opened[dim].values, plane)
        assert int(empty.read("channel_joint_law", {"joint_s1": 0, "joint_s2": 1}).values) == 2

    def test_a_store_without_a_channel_has_none_and_refuses_one(self, store):
        opened = store.open()
        assert not set(CHANNEL_DIMS) & set(opened.dims)
        assert not {name for name in opened.data_vars if name.startswith("channel")}
        assert not store.channel_done()
        with pytest.raises(StoreError, match="this dataset has no channel"):
            store.write_channel(channel_values())


class TestMemoryStore(StoreContract):
    def new_store(self, tmp_path, name: str = "sweep") -> ResultStore:
        return MemoryStore()

    def test_open_returns_a_copy(self, store):
        opened = store.open()
        opened["J_opt"][0, 0] = 99.0
        assert np.isnan(store.open()["J_opt"][0, 0])


class TestZarrStore(StoreContract):
    def new_store(self, tmp_path, name: str = "sweep") -> ResultStore:
        return ZarrStore(tmp_path / f"{name}.zarr")

    def test_a_new_store_object_on_the_same_path_sees_finished_cells(self, store):
        store.write_cell(1, 0, full_cell(make_template(), 1, 0))
        reopened = ZarrStore(store.path)
        assert reopened.exists()
        np.testing.assert_array_equal(reopened.done_mask(), [[False] * 3, [True, False, False]])
        assert_cell_is_tagged(reopened.open().load(), 1, 0)
        reopened.write_cell(0, 0, {"J_opt": 1.0})
        assert store.done_mask()[0, 0]

    def test_open_does_not_show_channel_values_without_their_flag(self, empty):
        empty.create(make_template(channel=CHANNEL))
        empty._write_chunks([(name, (), array) for name, array in channel_values().items()])
        assert np.isnan(empty.open().load()["channel_cost"].values).all()
        empty._write_chunks([("channel_done", (), np.array(True))])
        assert float(empty.open()["channel_cost"].sel(slots=2, channel_policy="voi_index")) == 200

    def test_each_block_of_cells_has_its_own_chunk_in_every_cell_variable(self, store):
        group = zarr.open_group(str(store.path), mode="r")
        for name in [*cell_variables(make_template()), "done"]:
            assert group[name].chunks[:2] == (1, BLOCK), name
            assert group[name].chunks[2:] == group[name].shape[2:], name
        assert group["A"].chunks == (1, 2, 2)

    def test_a_whole_block_is_written_as_one_chunk_per_variable(self, store):
        template_ = make_template()
        store.write_cells([(1, j, full_cell(template_, 1, j)) for j in range(BLOCK)])
        for name in [*cell_variables(template_), "done"]:
            written = sorted(p.relative_to(store.path / name).as_posix()
                             for p in (store.path / name).rglob("*") if p.is_file() and
                             p.name != "zarr.json")
            assert written == ["c/1/0" + "/0" * (template_[name].ndim - 2)], name

    def test_template_writes_no_data_chunks(self, store):
        chunk_files = [p for p in store.path.rglob("c/*") if p.is_file()]
        data_chunks = [p for p in chunk_files
                       if p.relative_to(store.path).parts[0] in make_template().data_vars]
        assert data_chunks == []

    def test_a_cell_write_touches_only_the_chunk_of_its_block(self, store):
        store.write_cell(1, 2, {"h": np.ones((5, 5))})
        written = sorted(p.relative_to(store.path / "h").as_posix()
                         for p in (store.path / "h").rglob("*") if p.is_file() and
                         p.name != "zarr.json")
        assert written == ["c/1/1/0/0"]  # theta 2 is in block 1

    def test_store_opens_with_plain_xarray_without_warnings(self, store):
        store.write_cell(0, 1, full_cell(make_template(), 0, 1))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            plain = xr.open_zarr(store.path).load()
        assert plain.sizes["g0"] == GRID
        assert_cell_is_tagged(plain, 0, 1)

    def test_metadata_is_consolidated_before_and_after_finalize(self, store):
        assert zarr.open_group(str(store.path), mode="r").metadata.consolidated_metadata
        store.finalize({"status": "succeeded"})
        consolidated = xr.open_zarr(store.path, consolidated=True)
        assert consolidated.attrs["status"] == "succeeded"

    def test_failed_create_leaves_nothing_behind(self, tmp_path):
        store = ZarrStore(tmp_path / "sweep.zarr")
        with pytest.raises(TypeError):
            store.create(make_template(attrs={"not json": object()}))
        assert not store.exists()
        assert list(tmp_path.iterdir()) == []
        store.create(make_template())
        assert store.exists()

    def test_template_of_many_cells_is_created_quickly(self, tmp_path):
        big = make_template(labels=[f"s{i}" for i in range(40)],
                            thetas=np.linspace(0.1, 5, 50), grid_points=63, curve_points=100)
        started = time.perf_counter()
        ZarrStore(tmp_path / "big.zarr").create(big)
        assert time.perf_counter() - started < allow(0.5)

    def test_reader_process_never_sees_a_torn_cell(self, tmp_path):
        # blocks of 3 thetas written cell by cell: each write reads, merges and
        # replaces its block's chunks while the reader reads them
        bigger = make_template(labels=["a", "b", "c"], thetas=np.linspace(0.1, 5, 8),
                               grid_points=15, curve_points=20, theta_chunk=3)
        store = ZarrStore(tmp_path / "live.zarr")
        store.create(bigger)
        context = multiprocessing.get_context("spawn")
        stop, ready = context.Event(), context.Event()
        snapshots = context.Value("i", 0)
        results = context.Queue()
        reader = context.Process(target=read_while_written,
                                 args=(str(store.path), stop, ready, snapshots, results))
        reader.start()
        try:
            assert ready.wait(allow(START_SECONDS)), "the reader did not start"
            order = np.random.default_rng(0).permutation(3 * 8)
            for count, index in enumerate(order, start=1):
                i, j = divmod(int(index), 8)
                store.write_cell(i, j, full_cell(bigger, i, j))
                if count % 8 == 0 and count < len(order):
                    # let the reader finish a snapshot of this partial state, however
                    # slow the machine; the writes in between still race its reads
                    seen = snapshots.value
                    wait_for(lambda: snapshots.value > seen, "the reader's next snapshot", 2, interval=0.01)
        finally:
            stop.set()
            reader.join(allow(6))
        report = results.get(timeout=allow(1))
        assert report["errors"] == []
        assert report["mid_write_snapshots"] >= 2, report
        assert report["snapshots"] > report["mid_write_snapshots"]


def read_while_written(path, stop, ready, snapshots, results):
    """Loop over the store while another process writes it; report every violation.

    Each cell's values all equal the cell's tag. Through plain ``xr.open_zarr`` (done
    read first), a done cell must be complete, and a cell not done may show each
    variable either absent or complete, never mixed. Through ``ZarrStore.open`` a
    cell is complete or entirely fill.
    """
    errors, count, mid_write = [], 0, 0
    ready.set()
    last_round = False
    while not last_round:
        last_round = stop.is_set()
        try:
            # alternate between a plain xarray reader and the store's own open()
            if count % 2 == 0:
                dataset = xr.open_zarr(path, chunks=None)
                done = dataset["done"].values  # first: the order a careful reader uses
                dataset = dataset.load()
            else:
                dataset = ZarrStore(path).open().load()
                done = dataset["done"].values
        except Exception as error:  # noqa: BLE001 - every failure is the finding
            errors.append(f"read failed: {error!r}")
            with snapshots.get_lock():
                snapshots.value += 1
            continue
        masked = count % 2 == 1
        count += 1
        mid_write += int(0 < done.sum() < done.size)
        tags = tag(*np.indices(done.shape))
        for name in cell_variables(dataset):
            if dataset[name].dtype == bool:
                continue
            values = dataset[name].values.reshape((*done.shape, -1))
            complete = (values == tags[..., None]).all(-1)
            absent = np.isnan(values).all(-1)
            reader = "open()" if masked else "xr.open_zarr"
            for i, j in zip(*np.nonzero(done & ~complete)):
                errors.append(f"{reader}: cell {i, j} done but {name} incomplete")
            # the store's open() masks cells not done; a plain reader may see a cell's
            # variables arrive one by one, but never a chunk half written
            partial = ~done & ~absent if masked else ~(complete | absent)
            for i, j in zip(*np.nonzero(partial)):
                errors.append(f"{reader}: cell {i, j} not done, {name} partly there")
        with snapshots.get_lock():
            snapshots.value += 1
    results.put({"errors": errors[:20], "snapshots": count, "mid_write_snapshots": mid_write})


def test_template_has_the_dims_of_the_spec():
    dataset = make_template(n=3, grid_points=[5, 7, 9], matrix_size=3)
    assert grid_dims(3) == ("g0", "g1", "g2")
    assert dataset["h"].dims == ("system", "theta", "g0", "g1", "g2")
    assert dataset["h"].shape == (2, 3, 5, 7, 9)
    assert dataset["grid_e2"].dims == ("system", "theta", "g2")
    assert dataset["curve_cost"].dims == ("system", "theta", "policy", "k")
    assert dataset["A"].dims == ("system", "row", "col")
    assert dataset["done"].dtype == bool and not dataset["done"].any()
    assert list(dataset["system"].values) == LABELS
    expected = {"A", "B", "C", "W", "V", "Q", "R", "S", "L", "Sigma", "M", "P_prior", "P_post",
                "K", "Xi", "base", "J_opt", "J_low", "J_high", "Psi_opt", "vi_iterations",
                "vi_converged", "vi_resolved", "edge_mass", "eta_low", "eta_high", "rate_opt", "regulation_opt",
                "grid_e0", "grid_e1",
                "grid_e2", "h", "Eh", "voi", "cost", "cost_std", "cost_se", "rate",
                "regulation", "param", "curve_param", "curve_cost", "curve_rate",
                "curve_regulation", "cl_psi", "cl_psi_se", "cl_lqg", "cl_rate", "done"}
    assert set(dataset.data_vars) == expected


def test_a_template_by_rate_has_rate_for_theta_and_theta_a_cell_variable():
    dataset = make_template(n=1, grid_points=[5], matrix_size=1, thetas=[0.05, 0.2], axis="rate")
    assert "theta" not in dataset.dims and "theta" not in dataset.coords
    assert dataset["J_opt"].dims == ("system", "rate") and dataset["theta"].dims == ("system", "rate")
    assert dataset["law_rate"].dims == ("system", "rate", "policy")
    np.testing.assert_array_equal(dataset["rate"].values, [0.05, 0.2])
    with pytest.raises(StoreError, match="in \\(0, 1\\]"):
        make_template(n=1, grid_points=[5], matrix_size=1, thetas=[0.5, 1.5], axis="rate")


def test_unpadded_gives_one_system_in_its_own_shape():
    store = MemoryStore()
    store.create(make_template(grid_points=[5, 7], sizes=[(1, 1, 1), (2, 1, 2)]))
    store.write_system(0, {"A": [[1.2]], "B": [[1.0]]})
    store.write_cell(0, 0, {"h": np.arange(5.0)})
    dataset = store.open()
    scalar = dataset.isel(system=0, theta=0)
    assert unpadded(scalar["h"]).dims == ("g0",) and "g1" not in unpadded(scalar["h"]).coords
    np.testing.assert_array_equal(unpadded(scalar["h"]).values, np.arange(5.0))
    np.testing.assert_array_equal(unpadded(scalar["A"]).values, [[1.2]])
    two = dataset.isel(system=1, theta=0)
    assert unpadded(two["h"]).shape == (5, 7) and unpadded(two["B"]).shape == (2, 2)
    # several systems, or a store without sizes: left as they are
    assert unpadded(dataset["h"]).sizes == dataset["h"].sizes
    old = make_template().isel(system=0, theta=0)
    assert unpadded(old["h"]).dims == ("g0", "g1")


def test_every_template_variable_says_what_it_holds():
    dataset = make_template()
    assert all(dataset[name].attrs.get("description") for name in dataset.data_vars)


@pytest.mark.parametrize("arguments, message", [
    (dict(labels=["a", "a"]), "labels: must be non-empty and unique"),
    (dict(thetas=[0.5, 0.1]), "thetas: must be a non-empty, strictly increasing"),
    (dict(grid_points=[5]), "grid_points: must be a positive integer or 2 of them"),
    (dict(curve_points=0), "curve_points: must be a positive integer"),
    (dict(theta_chunk=0), "theta_chunk: must be a positive integer"),
    (dict(sizes=[(1, 1, 1)]), "sizes: must be one"),
    (dict(sizes=[(3, 1, 1), (2, 1, 2)]), r"sizes: .* n <= 2"),
    (dict(sizes=[(1, 3, 1), (2, 1, 2)]), r"each <= 2"),
    (dict(grid_points=[5, 7], sizes=[(1, 1, 1), (2, 1, 2)], points=[7, 5]), r"points: .* at most its grid dims"),
    (dict(points=[5, 5]), "points: only with sizes"),
])
def test_template_refuses_an_inconsistent_layout(arguments, message):
    with pytest.raises(ValueError, match=message):
        make_template(**arguments)
