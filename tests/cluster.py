"""A real Dask cluster of separate processes on 127.0.0.1, for the drills and the load
benchmark: one ``dask scheduler`` and any number of ``dask worker`` processes.

Each process runs in its own session (process group), so that a kill takes a worker's
nanny and its worker process together. The scheduler keeps one port for its life, so
that a new scheduler started after a kill takes the old one's address, as a restarted
container would.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
from pathlib import Path

from dask.distributed import Client

from server import BIN, ENV, free_port
from waiting import START_SECONDS, allow, wait_for


class Cluster:
    """``dask scheduler`` and ``dask worker`` processes on loopback.

    Parameters
    ----------
    folder : path
        Where the processes' logs go.
    scheduler_env, worker_env : dict, optional
        Extra environment (Dask configuration, e.g. DASK_DISTRIBUTED__...).
    memory_limit : str, optional
        Each worker's --memory-limit.
    """

    def __init__(self, folder, *, scheduler_env=None, worker_env=None, memory_limit=None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.scheduler_env = {**ENV, **(scheduler_env or {})}
        self.worker_env = {**ENV, **(worker_env or {})}
        self.memory_limit = memory_limit
        self.scheduler: subprocess.Popen | None = None
        self.workers: dict[str, subprocess.Popen] = {}
        self._started = 0

    def _spawn(self, name: str, arguments: list[str], env: dict) -> subprocess.Popen:
        with open(self.folder / f"{name}.log", "ab") as log:
            return subprocess.Popen([str(BIN / "dask"), *arguments], env=env, stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True)

    def start_scheduler(self) -> None:
        self.scheduler = self._spawn("scheduler", [
            "scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
            self.scheduler_env)

        def listening():
            if self.scheduler.poll() is not None:
                raise RuntimeError(f"dask scheduler exited with {self.scheduler.returncode}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=allow(0.1)).close()
                return True
            except OSError:
                return False

        wait_for(listening, "the scheduler to listen", START_SECONDS)

    def start_worker(self) -> str:
        """Start one worker process; return its name."""
        name = f"worker-{self._started}"
        self._started += 1
        arguments = ["worker", self.address, "--nthreads", "1", "--no-dashboard",
                     "--host", "127.0.0.1", "--name", name]
        if self.memory_limit:
            arguments += ["--memory-limit", self.memory_limit]
        self.workers[name] = self._spawn(name, arguments, self.worker_env)
        return name

    def start(self, workers: int = 2) -> Cluster:
        self.start_scheduler()
        for _ in range(workers):
            self.start_worker()
        self.wait_for_workers(workers)
        return self

    @staticmethod
    def _kill(process: subprocess.Popen) -> None:
        if process.poll() is None:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        process.wait(allow(3))

    def kill_scheduler(self) -> None:
        """SIGKILL the scheduler."""
        self._kill(self.scheduler)

    def kill_worker(self, name: str) -> None:
        """SIGKILL a worker's nanny and its worker process."""
        self._kill(self.workers.pop(name))

    def kill_workers(self) -> None:
        for name in list(self.workers):
            self.kill_worker(name)

    def probe(self) -> Client:
        return Client(self.address, timeout=allow(2), set_as_default=False)

    def names(self) -> set[str]:
        """Names of the workers registered at the scheduler."""
        with self.probe() as probe:
            return {w["name"] for w in probe.scheduler_info(n_workers=-1)["workers"].values()}

    def wait_for_workers(self, count: int) -> None:
        with self.probe() as probe:
            probe.wait_for_workers(count, timeout=allow(START_SECONDS))

    def busy_worker(self, prefix: str = "cells-") -> str | None:
        """A worker running a task whose key starts with ``prefix``, by name, or None."""
        with self.probe() as probe:
            names = {address: w["name"]
                     for address, w in probe.scheduler_info(n_workers=-1)["workers"].items()}
            for address, keys in probe.processing().items():
                if any(str(key).startswith(prefix) for key in keys) and names.get(address) in self.workers:
                    return names[address]
        return None

    def on_scheduler(self, function):
        with self.probe() as probe:
            return probe.run_on_scheduler(function)

    def close(self) -> None:
        self.kill_workers()
        if self.scheduler is not None:
            self._kill(self.scheduler)

    def __enter__(self) -> Cluster:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
