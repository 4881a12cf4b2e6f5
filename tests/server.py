"""A real ``voi-sweep serve`` in a subprocess on 127.0.0.1, for the service tests.

The server runs in its own session (process group), so that killing it also kills the
worker processes of its embedded cluster.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import httpx

from waiting import START_SECONDS, allow, wait_for

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    """``voi-sweep serve`` on a free loopback port.

    Parameters
    ----------
    data : path or str
        The data root: a folder, or a URL (``s3://bucket/prefix``, kept as text).
    workers : int
        Worker processes of the embedded cluster (``--dask-workers``).
    api_workers : int
        API processes on the port (``--workers``).
    env : dict, optional
        Extra environment (VOI_SWEEP_TOKEN, VOI_SWEEP_MAX_RUNNING, ...).
    args : list of str, optional
        Extra arguments of ``voi-sweep serve``.
    folder : path, optional
        The server's working directory and where its log goes (default: beside ``data``;
        given, for a data root at a URL).
    """

    def __init__(self, data, *, workers: int = 1, api_workers: int = 1, env: dict | None = None,
                 args=(), folder=None):
        self.data = data if isinstance(data, str) and "://" in data else Path(data)
        self.workers, self.api_workers = workers, api_workers
        self.env = {**ENV, **(env or {})}
        self.args = list(args)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen | None = None
        self.folder = Path(folder) if folder is not None else None
        self.log = (self.folder or self.data.parent) / f"server-{self.port}.log"

    def start(self) -> Server:
        if isinstance(self.data, Path):
            self.data.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                [str(BIN / "voi-sweep"), "serve", "--port", str(self.port), "--data", str(self.data),
                 "--dask-workers", str(self.workers), "--workers", str(self.api_workers),
                 "--log-level", "warning", *self.args],
                env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                cwd=self.folder,
            )

        def answering() -> bool:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log.read_text()}")
            try:
                return httpx.get(f"{self.url}/health", timeout=allow(0.1)).status_code == 200
            except httpx.HTTPError:
                return False

        try:
            wait_for(answering, "the server to answer /health", START_SECONDS)
        except TimeoutError as error:
            self.kill()
            raise RuntimeError(f"{error}:\n{self.log.read_text()}") from None
        return self

    def kill(self) -> None:
        """SIGKILL the server and every process of its session (the cluster's workers too)."""
        if self.process is not None and self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.process.wait(allow(3))

    def stop(self) -> None:
        """SIGTERM (a graceful shutdown), then SIGKILL whatever is left."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(allow(3))
            except subprocess.TimeoutExpired:
                pass
        self.kill()

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
