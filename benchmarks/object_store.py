"""A Zarr store in an S3 bucket against the same store on local disk, in the same run.

Starts ``moto_server`` on 127.0.0.1 (``pip install -e '.[test]'`` brings it), lays out
the dataset of a sweep of SYSTEMS x THETAS scalar cells in both places, and times what a
sweep does to its store: create, write the cells a batch at a time (as a worker does),
read the done mask (as a resumed sweep does), one variable (as /data does) and the whole
dataset (as a figure or a download does). Medians of REPEATS, and each S3 time over the
local one.

    python benchmarks/object_store.py [--systems 10] [--thetas 10] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from storage.dataset import cell_variables, template  # noqa: E402
from storage.remote import Remote  # noqa: E402
from storage.zarr_store import ZarrStore  # noqa: E402


def start_moto() -> tuple[subprocess.Popen, str]:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    process = subprocess.Popen([str(Path(sys.executable).parent / "moto_server"), "-H", "127.0.0.1",
                                "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(300):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return process, f"http://127.0.0.1:{port}"
        except OSError:
            time.sleep(0.1)
    raise RuntimeError("moto_server did not listen")


def cell(dataset, values: float) -> dict:
    return {name: np.full(dataset[name].shape[2:], values, dtype=dataset[name].dtype)
            for name in cell_variables(dataset) if dataset[name].dtype != bool}


def measure(location, dataset, batch: int) -> dict[str, float]:
    store = ZarrStore(location)
    times = {}
    started = time.perf_counter()
    store.create(dataset)
    times["create"] = time.perf_counter() - started
    systems, thetas = dataset.sizes["system"], dataset.sizes["theta"]
    cells = [(s, t, cell(dataset, s + t / 100)) for s in range(systems) for t in range(thetas)]
    started = time.perf_counter()
    for i in range(0, len(cells), batch):
        store.write_cells(cells[i:i + batch])
    times[f"write {len(cells)} cells, {batch} a batch"] = time.perf_counter() - started
    for label, read in [("done mask", store.done_mask), ("one variable (J_opt)", lambda: store.read("J_opt")),
                        ("whole dataset", lambda: store.open().load())]:
        started = time.perf_counter()
        read()
        times[label] = time.perf_counter() - started
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", type=int, default=10)
    parser.add_argument("--thetas", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    dataset = template(labels=[f"s{i}" for i in range(args.systems)],
                       thetas=np.linspace(0.1, 5, args.thetas), policies=["voi", "quadratic"],
                       n=1, grid_points=101, curve_points=10, matrix_size=1, attrs={"sweep": "{}"})
    moto, endpoint = start_moto()
    os.environ.update(AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench",
                      AWS_DEFAULT_REGION="us-east-1", AWS_ENDPOINT_URL=endpoint)
    try:
        bucket = f"bench-{uuid.uuid4().hex[:8]}"
        Remote(f"s3://{bucket}").fs.mkdir(bucket)
        runs = {"local": [], "s3": []}
        with tempfile.TemporaryDirectory() as folder:
            for repeat in range(args.repeats):
                runs["local"].append(measure(Path(folder) / f"{repeat}.zarr", dataset, args.thetas))
                runs["s3"].append(measure(f"s3://{bucket}/{repeat}.zarr", dataset, args.thetas))
    finally:
        moto.terminate()
    print(f"{args.systems} x {args.thetas} cells, median of {args.repeats}, moto_server on loopback\n")
    print(f"| {'what':<32} | {'local':>8} | {'s3 (moto)':>9} | {'s3 / local':>10} |")
    print(f"|{'-' * 34}|{'-' * 10}|{'-' * 11}|{'-' * 12}|")
    for label in runs["local"][0]:
        local = statistics.median(run[label] for run in runs["local"])
        remote = statistics.median(run[label] for run in runs["s3"])
        print(f"| {label:<32} | {local:>7.3f}s | {remote:>8.3f}s | {remote / local:>9.1f}x |")


if __name__ == "__main__":
    main()
