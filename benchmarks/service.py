"""Benchmark of the service's read routes (/data, /health) against the issue's latency targets.

    python benchmarks/service.py [--quick] [--clients 16] [--requests 100] [--workers 2]
    python benchmarks/service.py --api-workers 2 [--rounds 2]   # 1 API process against 2

Starts a real ``voi-sweep serve`` (``tests/server.py``) on a free loopback port, with an
embedded LocalCluster of ``--workers`` processes, and a load generator in
``--client-processes`` more (2; ``multiprocessing``, spawned): ``--clients`` threads dealt
out among them, each with its own keep-alive connection (``KeepAlive``: plain sockets,
lighter than ``http.client``, so that the generator takes little of the 2 cores; both in
``benchmarks/load_generator.py``), each making
``--requests`` requests back to back (no think time), every phase capped at
``--phase-seconds`` of wall clock. One process of 16 threads is one GIL, which capped
what it could ask of two API processes; its CPU per request is in the table.
Requests not made by the cap are reported, not hidden. A request is an error unless it
answers 200 with a JSON document of the variable asked for (or, for /health, a status).

Each /data request selects one slice, drawn with a fixed seed (``--seed``): a point
(cost, cost_se, rate or param at one system, one theta, one policy; 60%), a policy row
(cost at one system and theta, all 6 policies; 20%) or a theta row (J_opt, J_low,
J_high or Psi_opt of one system, all 50 theta values; 20%). Theta values are drawn
uniformly from the sweep's range; the route takes the nearest.

Phases (rows of the table):

1. finished: /data on a finished sweep, the paper example with its Monte Carlo reduced
   to 100 trials x 200 steps and no closed loop (50 cells). Targets: p50 <= 20 ms,
   p99 <= 100 ms, 0 errors.
2. running: /data on a sweep while its cells are written: by default the paper example
   as it is (2000 x 1000 Monte Carlo, closed loop 200 x 2000: minutes, so that it
   outlasts phases 2 and 3; ``--running-trials``, ``--running-horizon``,
   ``--running-closed-loop``), cancelled once measured. Cells not yet done answer
   null. Targets: p99 <= 250 ms, 0 errors. The sweep's status is read before and
   after each measurement: a row measured while it was not running says so.
3. two running: /health polled by one client every ``--poll-interval`` seconds while
   two such sweeps run, the data clients off. Target: p99 <= 50 ms.
4. page: the finished sweep's page (``/sweeps/{id}/page``, its HTML) fetched
   ``--page-loads`` times by one client, still with two sweeps running; then each of its
   five figures fetched twice, the first render and the copy kept since. Targets: the
   page p99 <= 300 ms; a figure's second fetch is its kept copy (no render: under a tenth
   of the first).

Baselines, in the same run, for each phase:

* direct read: the same selections (the first ``--direct``), read in this process one
  after another with ``ZarrStore(path).read(variable, indexers)``; (a) on one store
  object reused, whose lazily opened dataset stays cached, and (b) on a fresh store
  object per read, which is what the route does (``Sweeps.store`` builds one per
  request). The ratios HTTP / direct give the cost of the HTTP layer; under 16 clients
  that is mostly queueing, so compare "server CPU / req" with the direct read's p50
  for the cost of one request.
* a trivial route, /health, under the same client load (phases 1 and 2), and polled
  by one client before any sweep runs (phase 3); in phase 1 also GET /sweeps/{id},
  a synchronous route with the registry dependency but no Zarr.

"server CPU / req" is the server process's CPU time (``/proc/<pid>/stat``, the Dask
workers excluded) over the phase, divided by the requests answered: with one uvicorn
process (one GIL) the server answers at most about 1 / (CPU per request) requests per
second, and by Little's law a closed loop of C clients then waits about
C x (CPU per request). "server run-queue wait" is the time the server's threads were
runnable but had no core (``/proc/<pid>/task/*/schedstat``), per second of the phase:
near 0 the latency is the server's own work; large, the machine is the bottleneck.

``--api-workers N`` runs only a comparison of API processes instead: phase 1's load (the
finished sweep, ``--clients`` clients, one /data slice a request) on ``voi-sweep serve
--workers 1`` and on ``--workers N``, one server after the other on the same data root,
``--rounds`` times in turn, each server warmed first (every process opens the store on
its first request). Target: N = 2 answers at least 1.6x the requests a second of one.
Then, on the last N-process server, the coordinating process is SIGKILLed while a sweep
runs: the seconds until another holds the lock and until the first resumed cell.

The machine has 2 cores, shared by the server, its Dask workers, the load generator
and other people's jobs; compare the ratios within a run, not times across runs.
BLAS threads are pinned to 1 in every process. The full run takes about 5 minutes;
``--quick`` runs in under a minute.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from urllib.parse import urlencode  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import httpx  # noqa: E402

from load_generator import LoadGenerator  # noqa: E402  (benchmarks/load_generator.py)
from server import Server  # noqa: E402  (tests/server.py)
from storage import DataRoot, Registry, ZarrStore  # noqa: E402

PAPER = json.loads((ROOT / "examples" / "paper.json").read_text())
POINT_VARIABLES = ("cost", "cost_se", "rate", "param")
THETA_ROW_VARIABLES = ("J_opt", "J_low", "J_high", "Psi_opt")
TERMINAL = ("succeeded", "failed", "cancelled")


# -- the sweeps --------------------------------------------------------------------------

def paper_sweep(name: str, trials: int, horizon: int, seed: int = 0,
                closed_loop: tuple[int, int] | None = None) -> dict:
    """The paper example with its Monte Carlo set to ``trials`` x ``horizon``.

    ``closed_loop``: (trials, horizon) of the closed-loop check, or None for none.
    """
    document = copy.deepcopy(PAPER)
    document["name"] = name
    document["monte_carlo"].update(trials=trials, horizon=horizon, seed=seed)
    document["closed_loop"] = (None if closed_loop is None
                               else {"trials": closed_loop[0], "horizon": closed_loop[1]})
    return document


def trials_by_horizon(text: str) -> tuple[int, int] | None:
    """``"200x2000"`` as (200, 2000); ``"none"`` as None."""
    if text.lower() == "none":
        return None
    trials, _, horizon = text.lower().partition("x")
    return int(trials), int(horizon)


def submit(url: str, document: dict) -> str:
    response = httpx.post(f"{url}/sweeps", json=document, timeout=30)
    assert response.status_code == 202, response.text
    return response.json()["id"]


def record_of(url: str, sweep_id: str) -> dict:
    return httpx.get(f"{url}/sweeps/{sweep_id}", timeout=30).json()


def wait_for(url: str, sweep_id: str, statuses: tuple[str, ...], seconds: float) -> dict:
    end = time.monotonic() + seconds
    while True:
        record = record_of(url, sweep_id)
        if record["status"] in statuses:
            return record
        if record["status"] in TERMINAL or time.monotonic() > end:
            raise RuntimeError(f"sweep {sweep_id} is {record['status']}, waited for {statuses}: "
                               f"{record['errors'][:3]}")
        time.sleep(0.2)


# -- the selections ----------------------------------------------------------------------

def selections(store: ZarrStore, count: int, seed: int) -> list[dict]:
    """``count`` random slices, each as the route's query and as the store's indexers."""
    rng = np.random.default_rng(seed)
    dataset = store.lazy()
    systems = [str(label) for label in dataset["system"].values]
    thetas = np.asarray(dataset["theta"].values, dtype=float)
    policies = [str(label) for label in dataset["policy"].values]
    chosen = []
    for draw in rng.uniform(size=count):
        system = int(rng.integers(len(systems)))
        theta = round(float(rng.uniform(thetas.min(), thetas.max())), 4)
        at_theta = int(np.abs(thetas - theta).argmin())  # nearest, as the route takes it
        policy = int(rng.integers(len(policies)))
        if draw < 0.6:
            variable = POINT_VARIABLES[int(rng.integers(len(POINT_VARIABLES)))]
            query = {"system": systems[system], "theta": theta, "policy": policies[policy]}
            indexers = {"system": system, "theta": at_theta, "policy": policy}
            kind = "point"
        elif draw < 0.8:
            variable = "cost"
            query = {"system": systems[system], "theta": theta}
            indexers = {"system": system, "theta": at_theta}
            kind = "policy row"
        else:
            variable = THETA_ROW_VARIABLES[int(rng.integers(len(THETA_ROW_VARIABLES)))]
            query = {"system": systems[system]}
            indexers = {"system": system}
            kind = "theta row"
        chosen.append({"variable": variable, "query": query, "indexers": indexers, "kind": kind})
    return chosen


def data_paths(sweep_id: str, chosen: list[dict]) -> list[tuple[str, str]]:
    return [(f"/sweeps/{sweep_id}/data/{s['variable']}?{urlencode(s['query'])}", s["variable"])
            for s in chosen]


# -- measurements in this process ---------------------------------------------------------

def cpu_seconds(pid: int) -> float:
    """User + system CPU of one process (not its children)."""
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def waiting_seconds(pid: int) -> float:
    """Seconds the process's threads spent runnable but waiting for a core (schedstat)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[1])
        except (OSError, IndexError, ValueError):
            pass  # a thread that ended meanwhile
    return total / 1e9


def over_http(load: LoadGenerator, server: Server, paths, clients: int, requests: int, seconds: float,
              interval: float = 0.0) -> dict:
    pid = server.process.pid
    cpu, waited = cpu_seconds(pid), waiting_seconds(pid)
    outcome = load.run(server.port, paths, clients, requests, seconds, interval)
    outcome["server_cpu"] = cpu_seconds(pid) - cpu
    outcome["server_wait"] = waiting_seconds(pid) - waited
    outcome["clients"] = clients
    return outcome


def fetch_times(url: str, paths: list[str], repeat: int = 1) -> dict:
    """One client fetching each path ``repeat`` times in turn, timing each answer."""
    latencies, errors = [], []
    started = time.perf_counter()
    with httpx.Client(base_url=url, timeout=120) as http:
        for path in paths * repeat:
            begun = time.perf_counter()
            response = http.get(path)
            latencies.append(time.perf_counter() - begun)
            if response.status_code != 200:
                errors.append(f"{path}: HTTP {response.status_code}")
    return {"latencies": latencies, "errors": errors, "unmade": 0,
            "wall": time.perf_counter() - started, "clients": 1}


FIGURES = ("value", "thresholds", "costs", "tradeoff", "excess")


def direct(path: Path, chosen: list[dict], fresh: bool) -> dict:
    """The selections read here, one after another, on one store or a fresh one per read."""
    reused = ZarrStore(path)
    reused.read(chosen[0]["variable"], chosen[0]["indexers"])  # opens and caches the dataset
    latencies, errors = [], []
    started = time.perf_counter()
    for selection in chosen:
        begun = time.perf_counter()
        try:
            store = ZarrStore(path) if fresh else reused
            store.read(selection["variable"], selection["indexers"])
        except Exception as error:  # noqa: BLE001 - every failure counts as an error
            errors.append(f"{type(error).__name__}: {error}")
        latencies.append(time.perf_counter() - begun)
    return {"latencies": latencies, "errors": errors, "unmade": 0,
            "wall": time.perf_counter() - started, "clients": 1}


def by_kind(chosen: list[dict], outcome_fresh: dict, outcome_reused: dict) -> list[str]:
    """Direct-read p50 per kind of selection (the HTTP latencies are not kept per kind)."""
    lines = []
    for kind in ("point", "policy row", "theta row"):
        picks = [i for i, s in enumerate(chosen) if s["kind"] == kind]
        if not picks:
            continue
        fresh = [outcome_fresh["latencies"][i] for i in picks]
        reused = [outcome_reused["latencies"][i] for i in picks]
        lines.append(f"| {kind} | {len(picks)} | {1e3 * np.median(reused):.1f} ms | "
                     f"{1e3 * np.median(fresh):.1f} ms |")
    return lines


# -- the table ----------------------------------------------------------------------------

def stats(outcome: dict) -> dict:
    latencies = np.asarray(outcome["latencies"]) * 1e3
    made = len(latencies)
    return {
        "requests": made, "errors": len(outcome["errors"]), "unmade": outcome["unmade"],
        "p50": float(np.percentile(latencies, 50)) if made else float("nan"),
        "p99": float(np.percentile(latencies, 99)) if made else float("nan"),
        "max": float(latencies.max()) if made else float("nan"),
        "rate": made / outcome["wall"] if outcome["wall"] else float("nan"),
        "cpu": 1e3 * outcome["server_cpu"] / made if "server_cpu" in outcome and made else None,
        "wait": outcome["server_wait"] / outcome["wall"] if "server_wait" in outcome else None,
        "client_cpu": 1e3 * outcome["client_cpu"] / made if "client_cpu" in outcome and made else None,
    }


def verdict(figures: dict, targets: dict, valid: bool = True) -> tuple[str, str]:
    """The target as text, and met / missed (with what missed)."""
    if not targets:
        return "", ""
    text = ", ".join(f"{name} <= {limit:g} ms" if name != "errors" else "0 errors"
                     for name, limit in targets.items())
    missed = [name for name, limit in targets.items() if not figures[name] <= limit]
    if figures["unmade"]:
        missed.append("requests not made by the cap")
    if not valid:
        return text, "not valid (sweep not running throughout)"
    return text, "met" if not missed else f"MISSED ({', '.join(missed)})"


def row(phase: str, what: str, outcome: dict, targets: dict | None = None, valid: bool = True,
        note: str = "") -> str:
    figures = stats(outcome)
    target, met = verdict(figures, targets or {}, valid)
    unmade = f" ({figures['unmade']} not made by the cap)" if figures["unmade"] else ""
    cpu = f"{figures['cpu']:.1f} ms" if figures["cpu"] is not None else ""
    wait = f"{figures['wait']:.2f}" if figures["wait"] is not None else ""
    client = f"{figures['client_cpu']:.2f} ms" if figures["client_cpu"] is not None else ""
    return (f"| {phase} | {what}{note} | {outcome['clients']} | {figures['requests']}{unmade} | "
            f"{figures['errors']} | {figures['p50']:.1f} | {figures['p99']:.1f} | "
            f"{figures['max']:.1f} | {figures['rate']:.0f} | {cpu} | {wait} | {client} | {target} | {met} |")


HEADER = ["| phase | measurement | clients | requests | errors | p50 ms | p99 ms | max ms | req/s "
          "| server CPU / req | server run-queue wait, s/s | client CPU / req | target | verdict |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]


def ratio_line(phase: str, http: dict, reused: dict, fresh: dict, health: dict | None) -> str:
    h, r, f = stats(http), stats(reused), stats(fresh)
    parts = [f"/data over direct read (reused store): p50 {h['p50'] / r['p50']:.1f}x, "
             f"p99 {h['p99'] / r['p99']:.1f}x",
             f"over direct read (fresh store per read): p50 {h['p50'] / f['p50']:.1f}x, "
             f"p99 {h['p99'] / f['p99']:.1f}x"]
    if health is not None:
        g = stats(health)
        parts.append(f"/data over /health under the same load: p50 {h['p50'] / g['p50']:.1f}x, "
                     f"p99 {h['p99'] / g['p99']:.1f}x")
    return f"- {phase}: " + "; ".join(parts)


def first_errors(label: str, outcome: dict) -> list[str]:
    if not outcome["errors"]:
        return []
    distinct = sorted(set(outcome["errors"]))[:3]
    return [f"- {label}: {len(outcome['errors'])} errors, e.g. " + "; ".join(distinct)]


# -- several API processes ----------------------------------------------------------------

def api_processes(server: Server, count: int) -> None:
    """Wait until ``count`` API processes answer on the server's port."""
    end = time.monotonic() + 600
    while True:
        pids = {int(httpx.get(f"{server.url}/health", timeout=30).headers["x-voi-sweep-process"])
                for _ in range(8 * count)}
        if len(pids) >= count:
            return
        if time.monotonic() > end:
            raise RuntimeError(f"{len(pids)} of {count} API processes answer")
        time.sleep(0.5)


def compare_api_workers(args, requests: int, seconds: float) -> int:
    """Phase 1's load on one API process and on ``args.api_workers``, in turn."""
    started = time.perf_counter()
    clients, rows, outcomes = args.clients, [], {1: [], args.api_workers: []}
    with tempfile.TemporaryDirectory(prefix="voi-sweep-bench-service-") as scratch, \
            LoadGenerator(args.client_processes) as load:
        data, paths = Path(scratch) / "data", None
        for number in range(args.rounds):
            for processes in (1, args.api_workers):
                with Server(data, workers=args.workers, api_workers=processes) as server:
                    api_processes(server, processes)
                    if paths is None:
                        sweep_id = submit(server.url, paper_sweep("paper example, finished", 100, 200))
                        wait_for(server.url, sweep_id, ("succeeded",), 900)
                        chosen = selections(ZarrStore(DataRoot(data).store_path(sweep_id)),
                                            clients * requests, args.seed)
                        paths = data_paths(sweep_id, chosen)
                    # every process opens the store and warms its routes
                    load.run(server.port, paths[:8 * 10 * processes], 8 * processes, 10, seconds)
                    average = os.getloadavg()[0]
                    outcome = load.run(server.port, paths, clients, requests, seconds)
                    figures = stats(outcome)
                    outcomes[processes].append(figures["rate"])
                    rows.append(f"| {number + 1} | {processes} | {figures['requests']} | "
                                f"{figures['errors']} | {figures['p50']:.1f} | {figures['p99']:.1f} | "
                                f"{figures['rate']:.0f} | {figures['client_cpu']:.2f} ms | "
                                f"{average:.1f} - {os.getloadavg()[0]:.1f} |")
                    if processes > 1 and number == args.rounds - 1:
                        failover = kill_the_coordinator(server, data)
    ratio = np.mean(outcomes[args.api_workers]) / np.mean(outcomes[1])
    print(f"voi-sweep API processes: {os.cpu_count()} cores; {clients} clients ({args.client_processes} "
          f"processes, "
          f"keep-alive, no think time), {requests} requests each, on the finished paper example "
          f"(100 x 200 Monte Carlo); embedded cluster of {args.workers} workers; "
          f"{time.perf_counter() - started:.0f} s in all.\n")
    print("| round | API processes | requests | errors | p50 ms | p99 ms | req/s | client CPU / req "
          "| load average |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"\n{args.api_workers} processes over 1: {ratio:.2f}x the requests a second "
          f"(target >= 1.6x: {'met' if ratio >= 1.6 else 'MISSED'})")
    print(f"\nFailover ({args.api_workers} processes, the paper example at 200 x 200 running, "
          f"the coordinating process SIGKILLed at load {failover['load']:.1f}): the lock taken "
          f"{failover['lock']:.1f} s after, the first resumed cell {failover['progress']:.1f} s after; "
          f"the sweep {failover['status']} ({failover['runs']} runs).")
    return 0


def kill_the_coordinator(server: Server, data: Path) -> dict:
    """SIGKILL the coordinating process mid-sweep; seconds to the new lock holder and to the
    first cell done after the kill."""
    lock = DataRoot(data).registry_dir / "api.lock"
    sweep_id = submit(server.url, paper_sweep("paper example, failover", 200, 200, seed=3))
    wait_for(server.url, sweep_id, ("running",), 120)
    while record_of(server.url, sweep_id)["progress"]["done"] == 0:
        time.sleep(0.05)
    victim, before = lock.read_text().strip(), record_of(server.url, sweep_id)["progress"]["done"]
    load = os.getloadavg()[0]
    os.kill(int(victim), signal.SIGKILL)
    killed = time.monotonic()
    taken = progressed = None
    while progressed is None:
        if taken is None and lock.read_text().strip() not in ("", victim):
            taken = time.monotonic() - killed
        if record_of(server.url, sweep_id)["progress"]["done"] > before:
            progressed = time.monotonic() - killed
        time.sleep(0.05)
    ended = wait_for(server.url, sweep_id, TERMINAL, 900)
    runs = Registry(DataRoot(data).registry_path).get(sweep_id).runs
    return {"lock": taken if taken is not None else progressed, "progress": progressed,
            "status": ended["status"], "runs": runs, "load": load}


# -- the run ------------------------------------------------------------------------------

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", type=int, default=16, help="concurrent data clients")
    parser.add_argument("--requests", type=int, help="requests per client (default 100; quick 10)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the server's cluster")
    parser.add_argument("--phase-seconds", type=float, help="wall-clock cap of each phase (120; quick 15)")
    parser.add_argument("--health-polls", type=int, help="polls of /health in phase 3 (1000; quick 200)")
    parser.add_argument("--poll-interval", type=float, default=0.01, help="seconds between /health polls")
    parser.add_argument("--direct", type=int, help="selections read directly per baseline (400; quick 100)")
    parser.add_argument("--running-trials", type=int,
                        help="Monte Carlo trials of the running sweeps (2000; quick 1000)")
    parser.add_argument("--running-horizon", type=int, help="steps of the running sweeps (1000; quick 500)")
    parser.add_argument("--running-closed-loop", metavar="TRIALSxHORIZON",
                        help="closed loop of the running sweeps (the paper's 200x2000; quick 100x1000; "
                             "'none')")
    parser.add_argument("--page-loads", type=int, help="loads of the sweep's page in phase 4 (50; quick 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the selections")
    parser.add_argument("--quick", action="store_true", help="small counts: under a minute")
    parser.add_argument("--api-workers", type=int, metavar="N",
                        help="only compare phase 1 on 1 and on N API processes (serve --workers N)")
    parser.add_argument("--rounds", type=int, default=2, help="with --api-workers: turns of 1 and N")
    parser.add_argument("--client-processes", type=int, default=2,
                        help="processes of the load generator, the clients dealt out among them")
    args = parser.parse_args(argv)
    quick = args.quick
    requests = args.requests or (10 if quick else 100)
    seconds = args.phase_seconds or (15.0 if quick else 120.0)
    polls = args.health_polls or (200 if quick else 1000)
    direct_count = args.direct or (100 if quick else 400)
    page_loads = args.page_loads or (10 if quick else 50)
    running_trials = args.running_trials or (1000 if quick else 2000)
    running_horizon = args.running_horizon or (500 if quick else 1000)
    closed_loop = trials_by_horizon(args.running_closed_loop or ("100x1000" if quick else "200x2000"))
    if args.api_workers:
        return compare_api_workers(args, requests, seconds)
    clients = args.clients
    count = clients * requests

    started = time.perf_counter()
    lines, notes = [], []
    with tempfile.TemporaryDirectory(prefix="voi-sweep-bench-service-") as scratch:
        server = Server(Path(scratch) / "data", workers=args.workers,
                        env={"VOI_SWEEP_MAX_RUNNING": "2"})
        with server, LoadGenerator(args.client_processes) as load:
            url = server.url
            # the load generator's process starts and imports before anything is timed
            load.run(server.port, [("/health", None)] * 4, 2 * args.client_processes, 2, 10.0)

            # phase 3's baseline: /health polled while no sweep runs
            idle_health = over_http(load, server, [("/health", None)] * polls, 1, polls, seconds,
                                    args.poll_interval)

            # phase 1: a finished sweep
            submitted = time.perf_counter()
            finished_id = submit(url, paper_sweep("paper example, finished", 100, 200))
            record = wait_for(url, finished_id, ("succeeded",), 900)
            finished_seconds = time.perf_counter() - submitted
            finished_path = DataRoot(server.data).store_path(finished_id)
            chosen = selections(ZarrStore(finished_path), count, args.seed)
            paths = data_paths(finished_id, chosen)
            over_http(load, server, paths[:4 * 10], 4, 10, seconds)  # warm the routes
            finished_http = over_http(load, server, paths, clients, requests, seconds)
            finished_health = over_http(load, server, [("/health", None)] * count, clients, requests,
                                        seconds)
            finished_record = over_http(load, server, [(f"/sweeps/{finished_id}", "")] * count,
                                        clients, requests, seconds)
            finished_reused = direct(finished_path, chosen[:direct_count], fresh=False)
            finished_fresh = direct(finished_path, chosen[:direct_count], fresh=True)
            kinds = by_kind(chosen[:direct_count], finished_fresh, finished_reused)
            lines += HEADER
            lines.append(row("1 finished", "/data", finished_http,
                             {"p50": 20, "p99": 100, "errors": 0}))
            lines.append(row("", "baseline: /health, same load", finished_health))
            lines.append(row("", "baseline: GET /sweeps/{id} (a sync route and the registry, no Zarr), "
                             "same load", finished_record))
            lines.append(row("", "baseline: direct read, reused store", finished_reused))
            lines.append(row("", "baseline: direct read, fresh store per read (as the route)",
                             finished_fresh))

            # phase 2: a sweep being written
            running_id = submit(url, paper_sweep("paper example, running", running_trials,
                                                 running_horizon, seed=1, closed_loop=closed_loop))
            wait_for(url, running_id, ("running",), 120)
            running_path = DataRoot(server.data).store_path(running_id)
            chosen = selections(ZarrStore(running_path), count, args.seed + 1)
            paths = data_paths(running_id, chosen)

            def while_running(measure, *sweep_ids):
                before = [record_of(url, i) for i in sweep_ids]
                outcome = measure()
                after = [record_of(url, i) for i in sweep_ids]
                valid = all(r["status"] == "running" for r in before + after)
                landed = sum(a["progress"]["done"] - b["progress"]["done"]
                             for a, b in zip(after, before))
                return outcome, valid, landed, after

            running_http, valid_http, landed_http, after = while_running(
                lambda: over_http(load, server, paths, clients, requests, seconds), running_id)
            running_health, valid_health, landed_health, _ = while_running(
                lambda: over_http(load, server, [("/health", None)] * count, clients, requests,
                                  seconds), running_id)
            running_reused, valid_reused, landed_reused, _ = while_running(
                lambda: direct(running_path, chosen[:direct_count], fresh=False), running_id)
            running_fresh, valid_fresh, landed_fresh, after = while_running(
                lambda: direct(running_path, chosen[:direct_count], fresh=True), running_id)
            lines.append(row("2 running", "/data", running_http, {"p99": 250, "errors": 0},
                             valid_http, f" ({landed_http} cells landed meanwhile)"))
            lines.append(row("", "baseline: /health, same load", running_health, valid=valid_health))
            lines.append(row("", "baseline: direct read, reused store", running_reused,
                             valid=valid_reused, note=f" ({landed_reused} cells landed)"))
            lines.append(row("", "baseline: direct read, fresh store per read (as the route)",
                             running_fresh, valid=valid_fresh, note=f" ({landed_fresh} cells landed)"))

            # phase 3: /health while two sweeps run, the data clients off
            second_id = submit(url, paper_sweep("paper example, running too", running_trials,
                                                running_horizon, seed=2, closed_loop=closed_loop))
            wait_for(url, second_id, ("running",), 120)
            two_health, valid_two, _, _ = while_running(
                lambda: over_http(load, server, [("/health", None)] * polls, 1, polls, seconds,
                                  args.poll_interval), running_id, second_id)
            lines.append(row("3 two running", "/health, one client polling", two_health,
                             {"p99": 50}, valid_two))
            lines.append(row("", "baseline: /health, one client polling, no sweep running",
                             idle_health))

            # phase 4: the finished sweep's page and its figures, two sweeps still running
            page, valid_page, _, _ = while_running(
                lambda: fetch_times(url, [f"/sweeps/{finished_id}/page"], page_loads),
                running_id, second_id)
            figures, valid_figures, _, _ = while_running(
                lambda: fetch_times(url, [f"/sweeps/{finished_id}/plots/{kind}.png"
                                          for kind in FIGURES], 2), running_id, second_id)
            first = {"latencies": figures["latencies"][:len(FIGURES)], "errors": figures["errors"],
                     "unmade": 0, "wall": sum(figures["latencies"][:len(FIGURES)]), "clients": 1}
            again = {"latencies": figures["latencies"][len(FIGURES):], "errors": [], "unmade": 0,
                     "wall": sum(figures["latencies"][len(FIGURES):]), "clients": 1}
            kept = stats(again)["max"] < 0.1 * stats(first)["p50"]
            lines.append(row("4 page", "the finished sweep's page (HTML), one client", page,
                             {"p99": 300, "errors": 0}, valid_page))
            lines.append(row("", "its five figures, first render", first, valid=valid_figures))
            lines.append(row("", "its five figures, fetched again", again, valid=valid_figures,
                             note=" (the kept copy)" if kept else " (NOT the kept copy: rendered again)"))

            for sweep_id in (running_id, second_id):
                httpx.delete(f"{url}/sweeps/{sweep_id}", timeout=30)
            progress = after[0]["progress"]
        for label, outcome in (("phase 1 /data", finished_http), ("phase 1 /health", finished_health),
                               ("phase 1 /sweeps/{id}", finished_record),
                               ("phase 1 direct, fresh", finished_fresh),
                               ("phase 2 /data", running_http), ("phase 2 /health", running_health),
                               ("phase 2 direct, fresh", running_fresh),
                               ("phase 3 /health", two_health), ("phase 4 page", page),
                               ("phase 4 figures", figures)):
            notes += first_errors(label, outcome)

    mc = PAPER["monte_carlo"]
    closed_loop_text = "none" if closed_loop is None else f"{closed_loop[0]} x {closed_loop[1]}"
    print(f"voi-sweep service benchmark: {os.cpu_count()} cores; the server (one uvicorn process) "
          f"runs an embedded LocalCluster of {args.workers} worker processes; the load generator "
          f"is one more process ({clients} client threads, keep-alive, no think time); "
          f"{requests} requests per client, phases capped at {seconds:.0f} s; "
          f"{'quick' if quick else 'full'} mode, {time.perf_counter() - started:.0f} s in all.")
    print(f"Finished sweep: the paper example ({len(mc['policies'])} policies, 50 theta values), "
          f"100 trials x 200 steps, no closed loop: {finished_seconds:.1f} s from submit to "
          f"succeeded ({record['progress']['done']} cells). Running sweeps: {running_trials} x "
          f"{running_horizon}, closed loop {closed_loop_text} (the first had "
          f"{progress['done']}/{progress['total']} cells when phase 2 ended); cancelled afterwards. Run-queue wait is summed over the "
          f"server's threads, so it can pass 1.\n")
    print("\n".join(lines))
    print("\nRatios:\n")
    print(ratio_line("1 finished", finished_http, finished_reused, finished_fresh, finished_health))
    print(ratio_line("2 running", running_http, running_reused, running_fresh, running_health))
    idle, busy = stats(idle_health), stats(two_health)
    print(f"- 3 two running: /health with two sweeps over /health idle: p50 "
          f"{busy['p50'] / idle['p50']:.1f}x, p99 {busy['p99'] / idle['p99']:.1f}x")
    print("\nDirect-read p50 by kind of selection (phase 1):\n")
    print("| kind | reads | reused store | fresh store per read |\n|---|---|---|---|")
    print("\n".join(kinds))
    if notes:
        print("\nErrors:\n")
        print("\n".join(notes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
