"""docker-compose.yml and the Dockerfile, checked against the code they deploy.

No Docker engine runs here, so nothing is built or started: the files are parsed, and
every command is parsed by the very CLI that would run it (the project's argparse
parser, Dask's click commands), every environment variable is matched with what the
code reads, and the ports, addresses and volume paths are matched with each other.
``tests/test_drills.py`` runs the same topology as processes on loopback.
"""
from __future__ import annotations

import json
import re
import shlex
from importlib.metadata import entry_points
from pathlib import Path

import dask.config
import pytest
import yaml

from service.cli import build_parser
from service.config import Settings

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]
BLAS = {"OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"}


def dockerfile() -> list[tuple[str, str]]:
    """(instruction, arguments) per instruction, continuation lines joined."""
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    lines = [line.strip() for line in text.splitlines()]
    return [tuple(line.split(None, 1)) for line in lines if line and not line.startswith("#")]


def dockerfile_env() -> dict[str, str]:
    env = {}
    for instruction, arguments in dockerfile():
        if instruction == "ENV":
            env.update(item.split("=", 1) for item in shlex.split(arguments))
    return env


def command(service: str) -> list[str]:
    value = SERVICES[service]["command"]
    return shlex.split(value) if isinstance(value, str) else list(value)


def environment(service: str) -> dict[str, str]:
    return {**dockerfile_env(), **{k: str(v) for k, v in SERVICES[service].get("environment", {}).items()}}


def settings_variables() -> set[str]:
    """The environment variables ``service.config.Settings`` reads."""
    names = set()
    for name, field in Settings.model_fields.items():
        alias = field.validation_alias
        names |= {choice for choice in getattr(alias, "choices", []) if choice.isupper()}
        names.add(f"VOI_SWEEP_{name.upper()}")
    return names


def dask_command(arguments: list[str]):
    """The click context of a ``dask SUBCOMMAND ...`` line (raises on an unknown option)."""
    assert arguments[0] == "dask", arguments
    commands = {entry.name: entry for entry in entry_points(group="dask_cli")}
    assert arguments[1] in commands, f"no `dask {arguments[1]}` command"
    return commands[arguments[1]].load().make_context(f"dask {arguments[1]}", arguments[2:])


def voi_sweep_command(arguments: list[str]):
    assert arguments[0] == "voi-sweep", arguments
    assert any(e.name == "voi-sweep" for e in entry_points(group="console_scripts"))
    return build_parser().parse_args(arguments[1:])


def healthcheck_url(service: str) -> str:
    test = SERVICES[service]["healthcheck"]["test"]
    assert test[0] == "CMD" and test[1] == "python"
    return re.search(r"urlopen\('([^']+)'", test[-1]).group(1)


def published(service: str) -> dict[int, int]:
    """container port -> host port."""
    pairs = (str(item).split(":") for item in SERVICES[service].get("ports", []))
    return {int(container): int(host) for host, container in pairs}


def mounts(service: str) -> dict[str, str]:
    """named volume -> path in the container."""
    return dict(str(item).split(":", 1) for item in SERVICES[service].get("volumes", []))


def test_every_service_runs_the_one_image_and_the_api_is_deployed():
    assert {"scheduler", "worker", "api"} <= set(SERVICES)
    assert {SERVICES[name]["image"] for name in SERVICES} == {"voi-sweep"}
    assert SERVICES["scheduler"]["build"] == "."


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_every_command_is_the_projects_or_dasks_cli_and_parses(service):
    arguments = command(service)
    if arguments[0] == "dask":
        dask_command(arguments)
    else:
        voi_sweep_command(arguments)


def test_the_dockerfile_command_is_the_api_on_every_interface():
    (cmd,) = [json.loads(arguments) for instruction, arguments in dockerfile() if instruction == "CMD"]
    args = voi_sweep_command(cmd)
    assert args.command == "serve" and args.host == "0.0.0.0"


def test_the_api_listens_on_every_interface_on_its_published_port_and_its_healthcheck():
    args = voi_sweep_command(command("api"))
    assert args.command == "serve" and args.host == "0.0.0.0"
    assert args.port in published("api")
    assert healthcheck_url("api") == f"http://127.0.0.1:{args.port}/health"
    assert args.scheduler is None, "the scheduler comes from DASK_SCHEDULER_ADDRESS"


def test_workers_and_api_reach_the_scheduler_on_its_port():
    scheduler = dask_command(command("scheduler")).params
    address = f"tcp://scheduler:{scheduler['port']}"
    assert dask_command(command("worker")).params["scheduler"] == address
    for service in ("api", "sweep"):
        assert environment(service)["DASK_SCHEDULER_ADDRESS"] == address


def test_the_dashboard_is_published_and_is_the_schedulers_healthcheck():
    dashboard = dask_command(command("scheduler")).params["dashboard_address"]
    port = int(dashboard.rsplit(":", 1)[1])
    assert port in published("scheduler")
    assert healthcheck_url("scheduler") == f"http://127.0.0.1:{port}/health"


def test_workers_scale_one_single_threaded_process_per_replica():
    params = dask_command(command("worker")).params
    assert params["nthreads"] == 1 and str(params["n_workers"]) == "1"
    assert "container_name" not in SERVICES["worker"], "a fixed name stops --scale worker=N"


def test_every_environment_variable_is_one_the_code_reads():
    known = settings_variables() | BLAS | {"PYTHONUNBUFFERED"}
    for service in SERVICES:
        for name in environment(service):
            if name.startswith("DASK_") and name != "DASK_SCHEDULER_ADDRESS":
                # Dask's own configuration: the key must exist in Dask's defaults
                (section, rest), = dask.config.collect_env({name: "1"}).items()
                assert section in dask.config.config, name
                continue
            assert name in known, f"{service}: {name} is read by nothing"


def test_the_api_answers_by_its_service_name_and_on_its_published_port(monkeypatch):
    """The other containers reach the API as http://api:PORT, the host as localhost:PORT:
    both are names of its Settings (without a token, any other is refused)."""
    from service.security import host_name

    for name, value in environment("api").items():
        monkeypatch.setenv(name, value)
    monkeypatch.delenv("VOI_SWEEP_TOKEN", raising=False)
    names = Settings().trusted_hosts
    port = voi_sweep_command(command("api")).port
    for host in ("api", f"localhost:{published('api')[port]}", f"127.0.0.1:{port}"):
        assert host_name(host) in names, host
    assert host_name("evil.example") not in names


def test_the_api_and_workers_share_one_named_volume_at_the_data_root():
    data = {service: environment(service)["VOI_SWEEP_DATA"] for service in ("api", "worker", "sweep")}
    assert set(data.values()) == {"/data"}
    for service in data:
        assert mounts(service) == {"data": "/data"}, service
    assert "data" in COMPOSE["volumes"]
    assert dockerfile_env()["VOI_SWEEP_DATA"] == "/data"


def test_blas_is_pinned_to_one_thread_in_the_image():
    env = dockerfile_env()
    assert {name: env.get(name) for name in BLAS} == dict.fromkeys(BLAS, "1")


def test_the_image_holds_every_package_and_installs_the_console_script():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = {name.split(".")[0] for name in project["tool"]["setuptools"]["packages"]}
    copied = {arguments.split()[0] for instruction, arguments in dockerfile() if instruction == "COPY"}
    assert packages | {"pyproject.toml", "examples"} <= copied
    assert any(instruction == "RUN" and "pip install" in arguments
               for instruction, arguments in dockerfile())


def test_long_running_services_restart_and_the_api_waits_for_a_healthy_scheduler():
    for service in ("scheduler", "worker", "api"):
        assert SERVICES[service]["restart"] in ("always", "unless-stopped", "on-failure"), service
    for service in ("worker", "api"):
        assert SERVICES[service]["depends_on"]["scheduler"]["condition"] == "service_healthy"
    assert "replicas" not in SERVICES["api"].get("deploy", {}), "one API per data root"
