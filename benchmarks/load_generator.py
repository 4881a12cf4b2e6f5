"""The load generator of ``benchmarks/service.py``: keep-alive clients in processes of their own.

``LoadGenerator`` runs ``drive`` in spawned processes, the clients dealt out among them;
each client is a thread with one ``KeepAlive`` connection, making its requests back to
back, and every answer is checked (``_answered``). Imported by the benchmark, not run.
"""
from __future__ import annotations

import json
import multiprocessing
import socket
import threading
import time

import numpy as np

__all__ = ["KeepAlive", "LoadGenerator", "drive"]


def _answered(status: int, body: bytes, expected: str | None) -> str | None:
    """None if the answer is right, else what is wrong with it."""
    if status != 200:
        return f"HTTP {status}: {body[:200]!r}"
    try:
        document = json.loads(body)
    except ValueError:
        return f"not JSON: {body[:200]!r}"
    if not expected:  # /health (None) or a sweep's record ("")
        return None if "status" in document else f"no status: {body[:200]!r}"
    if document.get("variable") != expected or "values" not in document:
        return f"not the variable {expected}: {body[:200]!r}"
    return None


class KeepAlive:
    """One keep-alive HTTP/1.1 connection for GETs whose answers carry a Content-Length.

    A third of ``http.client``'s CPU a request, which parses every answer's headers
    with the ``email`` package: the load generator shares the 2 cores with the server.
    """

    def __init__(self, port: int, timeout: float = 60):
        self.port, self.timeout = port, timeout
        self.socket: socket.socket | None = None
        self.buffer = b""

    def get(self, path: str) -> tuple[int, bytes]:
        """The answer's status and body."""
        if self.socket is None:
            self.socket = socket.create_connection(("127.0.0.1", self.port), timeout=self.timeout)
            self.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.buffer = b""
        self.socket.sendall(b"GET %s HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % (path.encode(), self.port))
        while (end := self.buffer.find(b"\r\n\r\n")) < 0:
            self._receive()
        head, self.buffer = self.buffer[:end + 2], self.buffer[end + 4:]
        field = head.lower().find(b"\r\ncontent-length:")
        if field < 0:
            raise ConnectionError(f"an answer without a Content-Length: {head[:200]!r}")
        length = int(head[field + 17:head.index(b"\r\n", field + 2)])
        while len(self.buffer) < length:
            self._receive()
        body, self.buffer = self.buffer[:length], self.buffer[length:]
        return int(head[9:12]), body

    def _receive(self) -> None:
        chunk = self.socket.recv(1 << 16)
        if not chunk:
            raise ConnectionError("the server closed the connection")
        self.buffer += chunk

    def close(self) -> None:
        if self.socket is not None:
            self.socket.close()
            self.socket = None


def drive(port: int, paths: list[tuple[str, str | None]], clients: int, requests: int,
          seconds: float, interval: float = 0.0) -> dict:
    """``clients`` threads; client i requests ``paths[i * requests:(i + 1) * requests]``.

    Returns the latencies (s) of the requests made, the errors, the requests not made
    by the wall-clock cap, the phase's wall time and this process's CPU seconds over it.
    """
    barrier = threading.Barrier(clients + 1)
    results = [None] * clients
    deadline = [0.0]

    def client(index: int) -> None:
        mine = paths[index * requests:(index + 1) * requests]
        latencies, errors, unmade = [], [], 0
        connection = KeepAlive(port)
        barrier.wait()
        for number, (path, expected) in enumerate(mine):
            if time.perf_counter() > deadline[0]:
                unmade = len(mine) - number
                break
            started = time.perf_counter()
            try:
                status, body = connection.get(path)
                elapsed = time.perf_counter() - started
                problem = _answered(status, body, expected)
            except (OSError, ValueError) as error:  # ConnectionError is an OSError
                elapsed = time.perf_counter() - started
                problem = f"{type(error).__name__}: {error}"
                connection.close()
            latencies.append(elapsed)
            if problem is not None:
                errors.append(problem)
            if interval:
                time.sleep(interval)
        connection.close()
        results[index] = (latencies, errors, unmade)

    threads = [threading.Thread(target=client, args=(index,)) for index in range(clients)]
    for thread in threads:
        thread.start()
    deadline[0] = time.perf_counter() + seconds
    started, cpu = time.perf_counter(), time.process_time()
    barrier.wait()
    for thread in threads:
        thread.join()
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu
    latencies = [value for result in results for value in result[0]]
    errors = [value for result in results for value in result[1]]
    return {"latencies": latencies, "errors": errors, "unmade": sum(r[2] for r in results),
            "wall": wall, "client_cpu": cpu}


class LoadGenerator:
    """``drive`` in ``processes`` spawned processes, the clients dealt out among them.

    One process of 16 client threads is one GIL: at some 0.3 ms of its CPU a request it
    could not ask much more than 1,500 requests a second of anyone, and it shares the 2
    cores with the server. Its CPU per request is reported ("client CPU / req").
    """

    def __init__(self, processes: int):
        self.processes = processes
        self.pool = multiprocessing.get_context("spawn").Pool(processes)

    def __enter__(self) -> LoadGenerator:
        return self

    def __exit__(self, *exc) -> None:
        self.pool.terminate()

    def run(self, port: int, paths: list[tuple[str, str | None]], clients: int, requests: int,
            seconds: float, interval: float = 0.0) -> dict:
        """As ``drive``; the wall time is the longest process's, the CPU their sum."""
        groups = [group for group in np.array_split(np.arange(clients), self.processes) if group.size]
        jobs = [self.pool.apply_async(drive, (port, paths[group[0] * requests:(group[-1] + 1) * requests],
                                              group.size, requests, seconds, interval))
                for group in groups]
        outcomes = [job.get() for job in jobs]
        return {"latencies": [value for o in outcomes for value in o["latencies"]],
                "errors": [value for o in outcomes for value in o["errors"]],
                "unmade": sum(o["unmade"] for o in outcomes), "wall": max(o["wall"] for o in outcomes),
                "client_cpu": sum(o["client_cpu"] for o in outcomes)}
