"""Paths under the data root: derived from the sweep id, never outside the root."""
from __future__ import annotations

import os
import uuid

import pytest

from storage.paths import DataRoot, PathError, parse_sweep_id

SWEEP_ID = uuid.UUID("12345678-1234-5678-1234-567812345678")


@pytest.fixture
def root(tmp_path) -> DataRoot:
    return DataRoot(tmp_path / "data")


def test_paths_are_derived_from_the_id(root):
    assert root.store_path(SWEEP_ID) == root.root / "sweeps" / str(SWEEP_ID) / "dataset.zarr"
    assert root.plots_dir(str(SWEEP_ID)) == root.root / "sweeps" / str(SWEEP_ID) / "plots"
    assert root.registry_path == root.root / "registry.sqlite3"


def test_hex_and_upper_case_ids_name_the_same_directory(root):
    assert root.sweep_dir(SWEEP_ID.hex) == root.sweep_dir(str(SWEEP_ID).upper())
    assert root.sweep_dir(SWEEP_ID.hex) == root.sweep_dir(SWEEP_ID)


@pytest.mark.parametrize("sweep_id", [
    "../../etc/passwd",
    "..",
    "/etc/passwd",
    "12345678-1234-5678-1234-567812345678/../../x",
    "{12345678-1234-5678-1234-567812345678}",
    "urn:uuid:12345678-1234-5678-1234-567812345678",
    "",
    "paper",
])
def test_id_that_is_not_a_uuid_is_refused(root, sweep_id):
    with pytest.raises(PathError, match="not a sweep id"):
        root.store_path(sweep_id)


@pytest.mark.parametrize("part, message", [
    ("../outside", "'..' refused"),
    ("sweeps/../../outside", "'..' refused"),
    ("/etc/passwd", "absolute path refused"),
    ("C:\\Windows", "absolute path refused"),
])
def test_inside_refuses_parts_that_climb_out(root, part, message):
    with pytest.raises(PathError, match=message):
        root.inside(part)


def test_symlink_out_of_the_root_is_refused(root, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (root.root / "sweeps").mkdir()
    os.symlink(outside, root.root / "sweeps" / str(SWEEP_ID))
    with pytest.raises(PathError, match="outside the data root"):
        root.store_path(SWEEP_ID)


def test_symlinked_sweeps_directory_is_refused(root, tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    os.symlink(outside, root.root / "sweeps")
    with pytest.raises(PathError, match="outside the data root"):
        root.sweep_dir(SWEEP_ID)


def test_purge_deletes_the_sweep_and_nothing_else(root):
    other = uuid.uuid4()
    for sweep_id in (SWEEP_ID, other):
        root.store_path(sweep_id).mkdir(parents=True)
    assert root.purge(SWEEP_ID) is True
    assert not root.sweep_dir(SWEEP_ID).exists()
    assert root.store_path(other).exists()
    assert root.purge(SWEEP_ID) is False


def test_purge_does_not_follow_a_symlink_inside_the_root(root):
    target = root.sweep_dir(uuid.uuid4())
    target.mkdir(parents=True)
    (target / "keep").write_text("kept")
    os.symlink(target, root.sweep_dir(SWEEP_ID))
    with pytest.raises(PathError, match="symlink"):
        root.purge(SWEEP_ID)
    assert (target / "keep").read_text() == "kept"


def test_parse_sweep_id_returns_the_uuid():
    assert parse_sweep_id(str(SWEEP_ID)) == SWEEP_ID
    assert parse_sweep_id(SWEEP_ID) is SWEEP_ID


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640)])
def test_a_saved_figure_has_the_mode_the_umask_gives_and_no_temporary_file_stays(root, umask, mode):
    before = os.umask(umask)
    try:
        root.save_figure(SWEEP_ID, "costs", "v1", b"\x89PNG first")
        root.save_figure(SWEEP_ID, "costs", "v1", b"\x89PNG second")  # replaced, mode kept
    finally:
        os.umask(before)
    path = root.plots_dir(SWEEP_ID) / "v1" / "costs.png"
    assert path.read_bytes() == b"\x89PNG second"
    assert path.stat().st_mode & 0o777 == mode
    assert os.listdir(path.parent) == ["costs.png"]


def test_a_figure_is_kept_for_one_version_and_a_new_version_drops_the_others(root):
    root.save_figure(SWEEP_ID, "costs", "v1", b"\x89PNG costs 1")
    root.save_figure(SWEEP_ID, "value-system0-theta1", "v1", b"\x89PNG value 1")
    assert root.figure(SWEEP_ID, "costs", "v1") == b"\x89PNG costs 1"
    assert root.figure(SWEEP_ID, "costs", "v2") is None  # another version's is never served
    root.save_figure(SWEEP_ID, "costs", "v2", b"\x89PNG costs 2")
    assert root.figure(SWEEP_ID, "costs", "v2") == b"\x89PNG costs 2"
    assert root.figure(SWEEP_ID, "value-system0-theta1", "v1") is None
    assert os.listdir(root.plots_dir(SWEEP_ID)) == ["v2"]
