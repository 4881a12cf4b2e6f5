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
import time
from pathlib import Path

import httpx

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
STARTUP_SECONDS = 60.0


def wait_for(condition, what: str, deadline: float = 60.0, interval: float = 0.1):
    """Poll ``condition`` until it returns something truthy; TimeoutError after ``deadline`` s."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"timed out after {deadline:.0f} s waiting for {what}")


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
        Worker processes of the embedded cluster.
    env : dict, optional
        Extra environment (VOI_SWEEP_TOKEN, VOI_SWEEP_MAX_RUNNING, ...).
    args : list of str, optional
        Extra arguments of ``voi-sweep serve``.
    folder : path, optional
        The server's working directory and where its log goes (default: beside ``data``;
        given, for a data root at a URL).
    """

    def __init__(self, data, *, workers: int = 1, env: dict | None = None, args=(), folder=None):
        self.data = data if isinstance(data, str) and "://" in data else Path(data)
        self.workers = workers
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
                 "--workers", str(self.workers), "--log-level", "warning", *self.args],
                env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                cwd=self.folder,
            )
        end = time.monotonic() + STARTUP_SECONDS
        while time.monotonic() < end:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log.read_text()}")
            try:
                if httpx.get(f"{self.url}/health", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.kill()
        raise RuntimeError(f"server did not answer in {STARTUP_SECONDS} s:\n{self.log.read_text()}")

    def kill(self) -> None:
        """SIGKILL the server and every process of its session (the cluster's workers too)."""
        if self.process is not None and self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.process.wait(30)

    def stop(self) -> None:
        """SIGTERM (a graceful shutdown), then SIGKILL whatever is left."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(30)
            except subprocess.TimeoutExpired:
                pass
        self.kill()

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
