"""``serve(settings, host=..., port=...)``: the API on one port, in one process or several.

Several processes (``settings.api_workers``, ``serve --workers N``) share the port in
uvicorn's own multi-process mode: its supervisor binds the socket, spawns the processes
and starts again any that dies. Each builds its app from the same settings; the first to
take the data root's lock coordinates the sweeps, and whoever outlives it takes them
over (``service.jobs``).

Without ``settings.scheduler``, the one embedded cluster is started here, in the
supervisor, and its address is given to every process: it outlives any of them, so the
process that takes over finds it running. (The API then writes the cells itself, as it
does for any cluster given by address: the coordinator lets workers write only to a
store they share, or to the disk of a LocalCluster of its own.)

This module imports little: the spawned processes unpickle ``_app`` before they answer
the supervisor's health checks, and importing the app takes seconds on a busy machine.
"""
from __future__ import annotations

import functools

__all__ = ["serve"]


def serve(settings, *, host: str, port: int, log_level: str = "info") -> None:
    """Serve the API on ``host:port`` in ``settings.api_workers`` processes, until stopped.

    Parameters
    ----------
    settings : service.config.Settings
    host, port
        Where to listen.
    log_level : str
        uvicorn's.
    """
    import uvicorn
    from uvicorn.supervisors import Multiprocess

    if settings.api_workers == 1:
        uvicorn.run(_app(settings), host=host, port=port, log_level=log_level)
        return
    from service.cluster import connect

    client = None
    if settings.scheduler is None:
        client, _ = connect(None, settings.workers)
        settings = settings.model_copy(update={"scheduler": client.scheduler.address})
    try:
        # uvicorn.run wants an import string for several processes; a factory that
        # pickles gives each process these very settings, the CLI's flags included
        config = uvicorn.Config(functools.partial(_app, settings), factory=True, host=host,
                                port=port, log_level=log_level, workers=settings.api_workers)
        Multiprocess(config, sockets=[config.bind_socket()]).run()
    finally:
        if client is not None:
            cluster = client.cluster
            client.close()
            cluster.close()


def _app(settings):
    from service.app import create_app

    return create_app(settings)
