"""The service's configuration: one ``Settings`` read from the environment (docs/configuration.md).

No other module reads the environment; the CLI's flags override these fields.

| variable | field |
|---|---|
| VOI_SWEEP_DATA | ``data``: a folder or an fsspec URL (``s3://bucket/prefix``) |
| VOI_SWEEP_REGISTRY | ``registry``: the local folder of the job registry |
| DASK_SCHEDULER_ADDRESS | ``scheduler`` |
| VOI_SWEEP_WORKERS | ``workers`` (of the embedded cluster; ``serve --dask-workers``) |
| VOI_SWEEP_API_WORKERS | ``api_workers`` (API processes; ``serve --workers``) |
| VOI_SWEEP_TOKEN | ``token`` |
| VOI_SWEEP_ALLOWED_HOSTS | ``allowed_hosts``: Host names the API answers besides loopback |
| VOI_SWEEP_MAX_FAILED_LOGINS | ``max_failed_logins``: wrong tokens per client address a minute |
| VOI_SWEEP_MAX_RUNNING | ``max_running`` (sweeps run at once; the rest queue) |
| VOI_SWEEP_URL | ``url``: the API the CLI's submit, status, list and cancel talk to |
| VOI_SWEEP_SCHEDULER_TIMEOUT | ``scheduler_timeout``: seconds a sweep waits for a lost scheduler |
| VOI_SWEEP_READ_CACHE_BYTES | ``read_cache_bytes``: finished sweeps' variables kept decoded |
| VOI_SWEEP_MAX_SYSTEMS, _THETAS, _GRID_POINTS, _STEPS, _BODY_BYTES | ``Limits`` |
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, BaseModel, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from service.security import LOOPBACK_HOSTS, host_name
from storage.remote import is_url

__all__ = ["EXAMPLES", "Limits", "Settings"]

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
"""The bundled sweep files (``voi-sweep example NAME``, the page's prefilled form)."""


class Limits(BaseModel):
    """Limits on what one sweep may ask for (``service.sweepfile.check_limits`` applies them).

    Attributes
    ----------
    max_systems : int
        VOI_SWEEP_MAX_SYSTEMS.
    max_thetas : int
        VOI_SWEEP_MAX_THETAS.
    max_grid_points : int
        VOI_SWEEP_MAX_GRID_POINTS: value-iteration grid points of one cell
        (points_per_dim ** n) when the sweep fixes points_per_dim.
    max_steps : int
        VOI_SWEEP_MAX_STEPS: simulated steps of the whole sweep.
    max_body_bytes : int
        VOI_SWEEP_MAX_BODY_BYTES: size of the sweep file.
    """

    max_systems: int = Field(default=1000, ge=1)
    max_thetas: int = Field(default=1000, ge=1)
    max_grid_points: int = Field(default=1_000_000, ge=1)
    max_steps: int = Field(default=10**11, ge=1)
    max_body_bytes: int = Field(default=10 * 2**20, ge=1)


class Settings(Limits, BaseSettings):
    """Everything the CLI and the API take from the environment.

    Attributes
    ----------
    data : str
        VOI_SWEEP_DATA: the data root (stores and figures): a folder, or an fsspec URL
        such as ``s3://bucket/prefix`` (credentials and endpoint from the usual
        variables, for S3 AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL...).
    registry : pathlib.Path or None
        VOI_SWEEP_REGISTRY: the local folder of the job registry and of the API's lock;
        ``registry_folder`` resolves the default.
    scheduler : str or None
        DASK_SCHEDULER_ADDRESS: a Dask cluster to use; None starts an embedded
        LocalCluster.
    workers : int or None
        VOI_SWEEP_WORKERS: worker processes of the embedded cluster (None: one per core);
        ``serve --dask-workers``.
    api_workers : int
        VOI_SWEEP_API_WORKERS: API processes on the one port (``serve --workers``); one
        of them coordinates the sweeps, every one serves reads and takes submissions.
    token : SecretStr or None
        VOI_SWEEP_TOKEN: when set, every route but /health and the login needs it, as a
        bearer token or the page's session cookie.
    allowed_hosts : list of str
        VOI_SWEEP_ALLOWED_HOSTS: Host names (comma-separated, any port; ``*`` for any) the
        API answers besides loopback; ``trusted_hosts`` says which apply.
    max_failed_logins : int
        VOI_SWEEP_MAX_FAILED_LOGINS: wrong tokens (login form or bearer) one client
        address may offer in a minute; then it gets 429 until a minute has passed since
        the oldest of them.
    max_running : int
        VOI_SWEEP_MAX_RUNNING: sweeps the API runs at once; later ones wait, queued.
    url : str
        VOI_SWEEP_URL: the API that the CLI's client commands talk to.
    scheduler_timeout : float
        VOI_SWEEP_SCHEDULER_TIMEOUT: seconds a running sweep waits for a lost (or not yet
        started) Dask scheduler to answer before it fails with that reason.
    read_cache_bytes : int
        VOI_SWEEP_READ_CACHE_BYTES: bytes of succeeded sweeps' variables each API process
        keeps decoded in memory for the REST reads (``service.reads``); 0 keeps none.
    """

    model_config = SettingsConfigDict(env_prefix="VOI_SWEEP_", extra="ignore",
                                      populate_by_name=True)

    data: str = "voi-sweep-data"
    registry: Path | None = None
    scheduler: str | None = Field(
        default=None, validation_alias=AliasChoices("scheduler", "DASK_SCHEDULER_ADDRESS"))
    workers: int | None = Field(default=None, ge=1)
    api_workers: int = Field(default=1, ge=1)
    token: SecretStr | None = None
    allowed_hosts: Annotated[list[str], NoDecode] = []
    max_failed_logins: int = Field(default=5, ge=1)
    max_running: int = Field(default=2, ge=1)
    url: str = "http://127.0.0.1:8000"
    scheduler_timeout: float = Field(default=120.0, gt=0)
    read_cache_bytes: int = Field(default=256 * 2**20, ge=0)

    @field_validator("data", mode="before")
    @classmethod
    def _path_as_text(cls, value):
        return os.fspath(value) if isinstance(value, os.PathLike) else value

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _host_names(cls, value):
        names = value.split(",") if isinstance(value, str) else value
        return [_host_name(str(name)) for name in names if str(name).strip()]

    @property
    def trusted_hosts(self) -> frozenset[str] | None:
        """The Host names the API answers; None for any.

        Without a token, loopback and ``allowed_hosts``: a page on another site cannot
        reach the API by DNS rebinding. With a token, any, unless ``allowed_hosts``
        names some (the token stops such a page).
        """
        if "*" in self.allowed_hosts or (self.token is not None and not self.allowed_hosts):
            return None
        return LOOPBACK_HOSTS | frozenset(self.allowed_hosts)

    @property
    def registry_folder(self) -> Path | None:
        """The registry's folder: ``registry``; else None, the data folder itself, or
        ``./voi-sweep-registry`` when the data root is a URL."""
        if self.registry is not None:
            return self.registry
        return Path("voi-sweep-registry") if is_url(self.data) else None

    @property
    def limits(self) -> Limits:
        """The sweep limits alone."""
        return Limits(**{name: getattr(self, name) for name in Limits.model_fields})


def _host_name(text: str) -> str:
    """A name of VOI_SWEEP_ALLOWED_HOSTS as ``service.security.host_name`` reads a Host
    header (``API``, ``api:8000`` -> ``api``; ``[::1]`` -> ``::1``), or ``*``."""
    name = text.strip()
    if name == "*":
        return name
    parsed = host_name(name)
    if parsed is None:
        raise ValueError(f"{name!r}: not a host name (an IPv6 address goes in brackets)")
    return parsed
