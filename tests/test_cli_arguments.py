"""The command line's own checks: counts and ports checked by argparse, and an output
folder or a scheduler that cannot be used refused in one line with status 2."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from waiting import START_SECONDS, allow

VOI_SWEEP = Path(sys.executable).parent / "voi-sweep"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
SCALAR = {"A": [[0.9]], "B": [[1.0]], "C": [[1.0]], "W": [[1.0]], "V": [[1.0]], "Q": [[1.0]], "R": [[1.0]]}


def voi_sweep(*args, env=None, quiet_seconds=START_SECONDS) -> subprocess.CompletedProcess:
    return subprocess.run([str(VOI_SWEEP), *map(str, args)], capture_output=True, text=True,
                          env={**ENV, **(env or {})}, timeout=allow(quiet_seconds))


@pytest.fixture
def spec_path(tmp_path) -> Path:
    path = tmp_path / "one.json"
    path.write_text(json.dumps({"name": "one", "systems": [{"label": "s", **SCALAR}], "theta": [1.0],
                                "monte_carlo": {"policies": ["voi"], "trials": 10, "horizon": 20}}))
    return path


@pytest.mark.parametrize("command, flag, value, reason", [
    ("run", "--workers", "-3", "must be a positive integer, got -3"),
    ("run", "--workers", "0", "must be a positive integer, got 0"),
    ("run", "--workers", "two", "not an integer: 'two'"),
    ("serve", "--workers", "0", "must be a positive integer, got 0"),
    ("serve", "--dask-workers", "-1", "must be a positive integer, got -1"),
    ("serve", "--max-running", "0", "must be a positive integer, got 0"),
    ("serve", "--port", "99999", "a port is 1..65535, got 99999"),
    ("serve", "--port", "0", "a port is 1..65535, got 0"),
])
def test_a_count_or_a_port_out_of_range_is_refused_by_argparse_naming_the_flag(
        spec_path, command, flag, value, reason):
    arguments = [command, spec_path] if command == "run" else [command]
    result = voi_sweep(*arguments, flag, value)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert f"argument {flag}: {reason}" in last, result.stderr


def _one_line(result, *fragments):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("voi-sweep: error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_an_unwritable_out_is_one_line_and_status_2(spec_path):
    _one_line(voi_sweep("run", spec_path, "--out", "/proc/nope", "--quiet"), "--out", "/proc/nope")


def test_an_unreachable_scheduler_is_one_line_and_status_2(spec_path, tmp_path):
    result = voi_sweep("run", spec_path, "--out", tmp_path / "out", "--quiet", "--scheduler", "tcp://127.0.0.1:1",
                       env={"VOI_SWEEP_SCHEDULER_TIMEOUT": "2"}, quiet_seconds=START_SECONDS + 2)
    _one_line(result, "--scheduler", "tcp://127.0.0.1:1")


def test_a_label_with_a_control_character_is_refused_by_run_in_one_line_naming_the_field(tmp_path):
    path = tmp_path / "nul.json"
    path.write_text(json.dumps({"name": "nul", "systems": [{"label": "s\x00t", **SCALAR}], "theta": [1.0]}))
    _one_line(voi_sweep("run", path, "--out", tmp_path / "out", "--quiet"),
              "systems[0].label", "control or bidirectional characters: U+0000")
    assert not (tmp_path / "out").exists()
