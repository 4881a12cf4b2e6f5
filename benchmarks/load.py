"""Load on the deployed topology: many small sweeps from many clients, with queries running.

    python benchmarks/load.py [--sweeps 50] [--clients 10] [--waves 2] [--workers 2]

starts ``dask scheduler``, ``--workers`` ``dask worker`` processes and ``voi-sweep serve
--scheduler`` on 127.0.0.1 (as docker-compose.yml does), then, per wave, has
``--clients`` threads submit ``--sweeps`` sweeps at once between them. Each client then
queries its sweeps (status, the sweep list, a data selection, /health) until they end.
It prints the figures quoted in docs/performance.md ("Load") and checks them:

- every sweep succeeds with every cell done, and none is lost or run twice: the registry
  lists each id once, and the scheduler saw exactly one run (one key token) per sweep;
- the API's resident memory (its process alone: the cluster is elsewhere) is sampled
  every half second; its growth from wave to wave is reported.
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from cluster import Cluster  # noqa: E402
from server import Server  # noqa: E402

TERMINAL = ("succeeded", "failed", "cancelled")


def small_sweep(index: int) -> dict:
    """Two scalar systems x two thetas, 50 trials x 100 steps: about a second of work."""
    return {
        "name": f"load-{index}",
        "systems": [{"label": f"s{k}", "A": 1.1 + 0.1 * k, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1}
                    for k in range(2)],
        "theta": [0.5, 2.0],
        "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10, "seed": index},
    }


class Sampler(threading.Thread):
    """RSS of one process every ``interval`` seconds: (seconds since start, MiB)."""

    def __init__(self, pid: int, interval: float = 0.5):
        super().__init__(daemon=True)
        self.process, self.interval = psutil.Process(pid), interval
        self.samples: list[tuple[float, float]] = []
        self.started = time.monotonic()
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            self.samples.append((time.monotonic() - self.started, self.process.memory_info().rss / 2**20))
            self._halt.wait(self.interval)

    def stop(self) -> None:
        self._halt.set()
        self.join()

    def now(self) -> float:
        return self.process.memory_info().rss / 2**20


def client_work(url: str, indices: list[int], barrier: threading.Barrier, out: dict, deadline: float) -> None:
    latencies, ids = [], []
    with httpx.Client(base_url=url, timeout=60) as http:
        barrier.wait()
        for index in indices:
            response = http.post("/sweeps", json=small_sweep(index))
            response.raise_for_status()
            ids.append(response.json()["id"])
        pending = set(ids)
        end = time.monotonic() + deadline
        while pending and time.monotonic() < end:
            for sweep_id in list(pending):
                for route in (f"/sweeps/{sweep_id}", "/sweeps?limit=20", "/health",
                              f"/sweeps/{sweep_id}/data/J_opt"):
                    started = time.perf_counter()
                    response = http.get(route)
                    latencies.append(time.perf_counter() - started)
                    if response.status_code >= 500:
                        raise RuntimeError(f"{route}: {response.status_code} {response.text}")
                    if route == f"/sweeps/{sweep_id}" and response.json()["status"] in TERMINAL:
                        pending.discard(sweep_id)
            time.sleep(0.2)
    out["ids"], out["latencies"], out["pending"] = ids, latencies, pending


def wave(url: str, first: int, sweeps: int, clients: int, deadline: float) -> dict:
    barrier = threading.Barrier(clients)
    outs = [{} for _ in range(clients)]
    threads = [threading.Thread(target=client_work, args=(url, list(range(first + c, first + sweeps, clients)),
                                                          barrier, outs[c], deadline))
               for c in range(clients)]
    started = time.monotonic()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    seconds = time.monotonic() - started
    if any("ids" not in out for out in outs):
        raise RuntimeError("a client failed (see its traceback above)")
    return {"seconds": seconds, "ids": [i for out in outs for i in out["ids"]],
            "latencies": [x for out in outs for x in out["latencies"]],
            "pending": set().union(*(out["pending"] for out in outs))}


def run_tokens(cluster: Cluster) -> set[str]:
    """The run tokens of every system and cells key the scheduler has seen."""
    keys = cluster.on_scheduler(lambda dask_scheduler: [str(t[0]) for t in dask_scheduler.transition_log])
    return {match.group(1) for key in keys if (match := re.match(r"(?:system|cells)-([0-9a-f]{12})-", key))}


def measure(sweeps: int = 50, clients: int = 10, waves: int = 2, workers: int = 2,
            deadline: float = 600.0, folder: Path | None = None) -> dict:
    """Run the load; return the figures, and raise AssertionError if a check fails."""
    folder = Path(folder or tempfile.mkdtemp(prefix="voi-sweep-load-"))
    env = {"DASK_DISTRIBUTED__ADMIN__LOW_LEVEL_LOG_LENGTH": "1000000"}
    with Cluster(folder / "cluster", scheduler_env=env).start(workers) as cluster, \
            Server(folder / "data", args=["--scheduler", cluster.address, "--max-running", "2"]) as server:
        time.sleep(2)  # let the idle API settle before its first sample
        sampler = Sampler(server.process.pid)
        sampler.start()
        figures = {"sweeps_per_wave": sweeps, "clients": clients, "workers": workers, "waves": []}
        idle = sampler.now()
        all_ids = []
        try:
            for number in range(waves):
                result = wave(server.url, number * sweeps, sweeps, clients, deadline)
                all_ids += result["ids"]
                assert not result["pending"], f"sweeps still running after {deadline} s: {result['pending']}"
                latencies = sorted(result["latencies"])
                figures["waves"].append({
                    "seconds": round(result["seconds"], 1),
                    "queries": len(latencies),
                    "query_p50_ms": round(1000 * statistics.median(latencies), 1),
                    "query_p95_ms": round(1000 * latencies[int(0.95 * (len(latencies) - 1))], 1),
                    "query_max_ms": round(1000 * latencies[-1], 1),
                    "rss_end_mib": round(sampler.now(), 1),
                })
        finally:
            sampler.stop()
        with httpx.Client(base_url=server.url, timeout=60) as http:
            listed = http.get("/sweeps", params={"limit": 1000}).json()
            records = [http.get(f"/sweeps/{i}").json() for i in all_ids]
        # none lost, none twice: each id once in the registry, each succeeded with every cell
        assert len(set(all_ids)) == len(all_ids) == sweeps * waves
        assert listed["total"] == len(all_ids) and sorted(s["id"] for s in listed["sweeps"]) == sorted(all_ids)
        bad = [r for r in records if r["status"] != "succeeded" or r["progress"]["done"] != r["progress"]["total"]
               or r["progress"]["failed"]]
        assert not bad, bad[:3]
        assert len(run_tokens(cluster)) == len(all_ids), "some sweep ran more than once (or not at all)"
        rss = [mib for _, mib in sampler.samples]
        figures.update(rss_idle_mib=round(idle, 1), rss_peak_mib=round(max(rss), 1),
                       rss_samples=len(rss),
                       rss_timeline_mib=[round(mib) for t, mib in sampler.samples[::20]])
        return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweeps", type=int, default=50, help="sweeps per wave (default 50)")
    parser.add_argument("--clients", type=int, default=10, help="client threads (default 10)")
    parser.add_argument("--waves", type=int, default=2, help="waves, one after the other (default 2)")
    parser.add_argument("--workers", type=int, default=2, help="dask worker processes (default 2)")
    args = parser.parse_args()
    figures = measure(args.sweeps, args.clients, args.waves, args.workers)
    print(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
