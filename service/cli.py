"""The ``voi-sweep`` command line (docs/service.md, "The command line").

User errors (a bad sweep file, a refused grid, an unknown sweep id, an unreachable
server, a missing or wrong token) print one line and exit with status 2; nothing prints
a traceback for them. ``submit --wait`` exits with status 1 when the sweep fails or is
cancelled.

``submit``, ``status``, ``list`` and ``cancel`` talk to a running API through
``service.client``: ``--url`` (default VOI_SWEEP_URL, else http://127.0.0.1:8000) and
``--token`` (default VOI_SWEEP_TOKEN).
"""
from __future__ import annotations

import os

# One BLAS thread per process: the solver's matrices are small, and on a shared
# machine threads only contend (measured: 5-10x slower with two threads under load).
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import concurrent.futures  # noqa: E402
import json  # noqa: E402
import multiprocessing  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import uuid  # noqa: E402
from pathlib import Path  # noqa: E402

from service.terminal import printable  # noqa: E402


class UserError(Exception):
    """An error the user can fix; printed as one line."""


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C; its message is the line to print."""


def _close(client, owned: bool) -> None:
    """Close ``client``, and its cluster when this process started it."""
    cluster = client.cluster if owned else None
    client.close()
    if cluster is not None:
        cluster.close()


def _close_started(connecting: concurrent.futures.Future) -> None:
    """``_close`` the client that ``connecting`` gave, if it gave one."""
    if connecting.exception() is None:
        _close(*connecting.result())


def _settings(**overrides):
    """``Settings`` from the environment; a malformed variable is a user error."""
    from pydantic import ValidationError

    from service.config import Settings

    try:
        return Settings(**overrides)
    except ValidationError as error:
        faults = "; ".join(f"{'.'.join(map(str, item['loc']))}: {item['msg']}"
                           for item in error.errors())
        raise UserError(f"invalid configuration: {faults}") from None


def _data_root(location, registry=None, *, flag: str):
    """The ``storage.DataRoot`` at ``location``; a root that cannot be used (an unknown
    URL scheme, no bucket, refused credentials) is a user error naming the setting."""
    from storage import DataRoot
    from storage.errors import DataRootError

    try:
        return DataRoot(location, registry=registry)
    except DataRootError as error:
        raise UserError(f"VOI_SWEEP_DATA ({flag}): {error}") from None
    except OSError as error:  # a folder that cannot be made: read-only, or under a file
        raise UserError(f"{flag}: cannot write to {location}: {error.strerror or error}") from None


def _load(path: str):
    from service.sweepfile import load_spec

    try:
        return load_spec(Path(path))
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None


def command_solve(args) -> None:
    """Solve the value iteration of every (system, theta) cell and print a table."""
    from tqdm import tqdm

    from workers.by_rate import PriceFinder
    from workers.model import derive
    from workers.value_iteration import solve

    spec = _load(args.spec)
    settings = spec.settings()
    rows, rates = [], []
    with tqdm(total=len(settings.labels) * len(settings.thetas), desc="solve", unit="cell",
              disable=args.quiet, file=sys.stderr) as bar:
        for index, system in enumerate(spec.systems):
            model = derive(system.plant)
            # a sweep by rate: each target's price, warm-started from the last (workers.by_rate)
            prices = PriceFinder(settings.problem(model, index), settings.solver_options) if settings.by_rate else None
            for theta_index in range(len(settings.thetas)):
                started = time.perf_counter()
                problem = settings.problem(model, index, theta_index)
                if prices is None:
                    solution = solve(problem, **settings.solver_options)
                else:
                    found = prices.solve(float(settings.thetas[theta_index]))
                    bar.update()
                    if found.solutions is None:  # rate 1: theta = 0, every step sends
                        continue
                    solution = found.solutions[0]
                    rates.append((float(settings.thetas[theta_index]), float(found.rates[0])))
                rows.append((printable(system.label), problem.loss, solution, time.perf_counter() - started))
                bar.update(prices is None)
    if args.json:
        records = [_solution_record(*row) for row in rows]
        for record, (target, rate) in zip(records, rates):
            record.update(target_rate=target, rate=rate)
        print(json.dumps(records, indent=1))
        return
    if rates:
        print(f"{'system':<12} {'loss':>6} {'rate':>8} {'theta':>10} {'rate met':>12} {'J*':>10} {'eta_low':>9} "
              f"{'eta_high':>9} {'time s':>7}")
        for (label, loss, solution, seconds), (target, rate) in zip(rows, rates):
            print(f"{label:<12} {loss:>6.3g} {target:>8.4g} {solution.theta:>10.5g} {rate:>12.9f} "
                  f"{solution.J:>10.6f} {solution.eta_low:>9.4f} {solution.eta_high:>9.4f} {seconds:>7.3f}")
        return
    grids = ["x".join(str(k) for k in solution.points_per_dim) for _, _, solution, _ in rows]
    # as wide as the widest grid: four axes of 101 points take 15 characters
    width = max([11, *map(len, grids)])
    print(f"{'system':<12} {'loss':>6} {'theta':>8} {'J*':>10} {'bracket width':>13} {'iter':>5} {'conv':>4} "
          f"{'res':>3} {'eta_low':>9} {'eta_high':>9} {'edge mass':>9} {'grid':>{width}} {'time s':>7}")
    for (label, loss, solution, seconds), grid in zip(rows, grids):
        print(f"{label:<12} {loss:>6.3g} {solution.theta:>8.4g} {solution.J:>10.6f} "
              f"{solution.J_high - solution.J_low:>13.1e} {solution.iterations:>5} "
              f"{'yes' if solution.converged else 'NO':>4} {'yes' if solution.resolved else 'NO':>3} "
              f"{solution.eta_low:>9.4f} "
              f"{solution.eta_high:>9.4f} {solution.edge_mass:>9.1e} {grid:>{width}} {seconds:>7.3f}")


def _solution_record(label, loss, solution, seconds) -> dict:
    return dict(
        system=label, loss=loss, theta=solution.theta, J=solution.J, J_low=solution.J_low,
        J_high=solution.J_high, iterations=solution.iterations, converged=solution.converged,
        resolved=solution.resolved,
        eta_low=solution.eta_low, eta_high=solution.eta_high, edge_mass=solution.edge_mass,
        points_per_dim=list(solution.points_per_dim), seconds=seconds,
    )


def _positive(text: str) -> int:
    """An argparse type: a positive integer."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _port(text: str) -> int:
    """An argparse type: a TCP port, 1..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 1..65535, got {value}")
    return value


def _writable(folder: Path) -> None:
    """Refuse, in one line, an output folder that cannot be made or written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".voi-sweep-probe-"):
            pass
    except OSError as error:
        raise UserError(f"--out: cannot write to {folder}: {error.strerror or error}") from None


CONNECT_SECONDS = 20.0
"""At most this long ``run --scheduler`` waits for the scheduler to answer (less when
VOI_SWEEP_SCHEDULER_TIMEOUT is less)."""


def _run_client(scheduler: str | None, settings, workers: int | None):
    """The run's Dask client, and whether this process started its cluster: of the
    scheduler at ``scheduler``, else of an embedded cluster of ``workers`` workers."""
    if scheduler:
        return _connected(scheduler, settings.scheduler_timeout), False
    from service.cluster import connect

    # the semaphores of the workers' queues, which this process leaves on a Ctrl-C (see
    # command_run), are cleaned up by multiprocessing's tracker, which need not warn
    sys.warnoptions.append("ignore:resource_tracker:UserWarning")
    # a cluster of this run alone, at normal priority: it has no API to yield to
    return connect(None, workers or settings.workers, lowered=False)[0], True


def _connected(address: str, timeout: float):
    """A Dask client of the scheduler at ``address``; one that does not answer is a user error."""
    from service.cluster import connect

    try:
        client, _ = connect(address, timeout=min(timeout, CONNECT_SECONDS))
    except (OSError, TimeoutError, ValueError) as error:
        reason = "; ".join(line.strip() for line in str(error).splitlines() if line.strip())
        raise UserError(f"--scheduler: no Dask scheduler answers at {address}: {reason or type(error).__name__}") \
            from None
    return client


def _slug(name: str) -> str:
    slug = "".join(c if c.isalnum() or c in "-_." else "-" for c in name.strip()).strip("-.")
    return slug or "sweep"


def command_run(args) -> None:
    """Run a sweep here (embedded LocalCluster unless an address is given)."""
    import importlib

    from tqdm import tqdm

    settings = _settings()
    spec = _load(args.spec)
    # only a valid file and output load Dask, xarray and zarr: a bad one is refused at once.
    # The output: a folder, or a prefix at a URL (s3://bucket/prefix).
    root = _data_root(args.out or settings.data, flag="--out").root
    if not isinstance(root, str):
        _writable(root)
    out = str(root).rstrip("/")
    name = _slug(spec.name or Path(args.spec).stem)
    cancel = threading.Event()

    def interrupted(signum, frame):
        # The first Ctrl-C cancels: the cells in flight stop within a moment and every
        # finished cell is kept, for a second run to resume. A second one quits at once.
        if cancel.is_set():
            raise KeyboardInterrupt
        cancel.set()

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGINT) if main_thread else None
    scheduler = args.scheduler or settings.scheduler
    if not scheduler and main_thread:
        # A Ctrl-C at a terminal goes to the whole process group: the embedded workers
        # start with SIGINT ignored (they inherit that), so that this process alone says
        # what it means. While they start (a few seconds) a Ctrl-C is ignored here too.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the cluster starts while this process imports the rest and lays out the store
    starting = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="voi-sweep-cluster")
    connecting = starting.submit(_run_client, scheduler, settings, args.workers)
    starting.shutdown(wait=False)
    try:
        from storage import ZarrStore
        from service.coordinator import run
        from service.outcomes import progress_total

        # the figures' imports (matplotlib) while the cluster starts, which mostly waits
        threading.Thread(target=importlib.import_module, args=("service.figures",), daemon=True).start()

        store = ZarrStore(f"{out}/{name}.zarr" if isinstance(root, str) else root / f"{name}.zarr")
        if store.exists():
            print(f"resuming {store.path}", file=sys.stderr)
        client, owned = connecting.result()
    except BaseException:
        # a refusal (the scheduler, the store) or a Ctrl-C: the cluster started for nothing
        connecting.add_done_callback(_close_started)
        if main_thread:
            signal.signal(signal.SIGINT, previous)
        raise
    if main_thread:
        signal.signal(signal.SIGINT, interrupted)
    bar = tqdm(total=progress_total(spec), desc=name, unit="cell",
               disable=args.quiet, file=sys.stderr)

    def progress(done, total, failed):
        bar.n = done + failed
        bar.set_postfix(failed=failed, refresh=False)
        bar.refresh()

    try:
        outcome = run(spec, store, client, progress=progress, cancel=cancel, cell_seconds=settings.cell_seconds)
    except BaseException:
        cancel.set()
        _close(client, owned)
        raise
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
        bar.close()
    if outcome.status == "cancelled":
        message = (f"voi-sweep: interrupted: {outcome.done}/{outcome.total} cells done and kept in "
                   f"{store.path}; run it again to resume")
        if owned:
            # Every finished cell is stored and the store says "cancelled": the embedded
            # workers need no orderly close (seconds). They are stopped first, so that none
            # logs its lost scheduler after the message.
            for worker in multiprocessing.active_children():
                worker.kill()
            print(message, file=sys.stderr, flush=True)
            sys.stdout.flush()
            os._exit(130)
        _close(client, owned)
        raise Interrupted(message)
    # the cluster closes (its workers exit) while the figures are drawn
    closing = threading.Thread(target=_close, args=(client, owned), name="voi-sweep-close")
    closing.start()
    try:
        dataset = store.open()
        from service.figures import kinds_of, render_png, save_plot
        from storage.remote import Remote

        # the figures against plant parameters too, when the sweep has templates
        kinds = kinds_of(dataset)
        for kind in kinds:
            if isinstance(root, str):
                Remote(out).write(f"{name}-{kind}.png", render_png(dataset, kind))
            else:
                save_plot(dataset, kind, root / f"{name}-{kind}.png")
    finally:
        closing.join()
    print(summary_table(dataset))
    if outcome.channel is not None:
        print("\n" + channel_table(dataset))
    channel = "" if outcome.channel is None else f", the channel {outcome.channel}"
    print(f"\n{outcome.done}/{outcome.total} cells done, {outcome.failed} failed{channel}, "
          f"{outcome.seconds:.1f} s wall, {outcome.compute_seconds:.1f} s of compute; "
          f"store {store.path}; plots {out}/{name}-{{{','.join(kinds)}}}.png")
    for error in outcome.errors[:10]:
        axis = "rate" if "rate" in error else "theta"
        where = f"system {error['system']}, {axis} {error[axis]:.4g}: " if "system" in error else ""
        print(printable(f"  failed: {where}{error['error']}"))
    if outcome.status != "succeeded":
        raise UserError(f"sweep {outcome.status}: {outcome.reason or f'{outcome.failed} cells failed'}")


def summary_table(dataset) -> str:
    """Per system and theta: J*, and each policy's cost with its standard error."""
    import numpy as np

    from storage.names import RATE

    policies = [str(p) for p in dataset.policy.values]
    labels = [printable(label) for label in dataset.system.values]
    width = max([12, *map(len, labels)])  # pole[a=1.3,w=0.001]
    # a lossy sweep says each system's loss (a store laid out before the loss has none)
    losses = dataset["loss"].values if "loss" in dataset.coords else np.zeros(len(labels))
    lossy = bool(np.any(losses > 0))
    # a sweep by rate: a row per target rate, with the price that meets it (a variable)
    by_rate = RATE in dataset.dims
    lines = [f"{'system':<{width}} " + (f"{'loss':>6} " if lossy else "")
             + (f"{'rate':>7} {'theta':>9} " if by_rate else f"{'theta':>7} ") + f"{'J*':>9} "
             + " ".join(f"{p:>16}" for p in policies)]
    J = dataset.J_opt.values
    cost, se = dataset.cost.values, dataset.cost_se.values
    prices = dataset.theta.values if by_rate else None
    for s, label in enumerate(labels):
        for t, value in enumerate(dataset[RATE if by_rate else "theta"].values):
            cells = " ".join(f"{cost[s, t, p]:>9.5f}+-{se[s, t, p]:<6.1e}" for p in range(len(policies)))
            loss = f"{losses[s]:>6.3g} " if lossy else ""
            where = f"{value:>7.4g} {prices[s, t]:>9.5g} " if by_rate else f"{value:>7.3f} "
            lines.append(f"{label:<{width}} {loss}{where}{J[s, t]:>9.5f} {cells}")
    return "\n".join(lines)


def channel_table(dataset) -> str:
    """The channel the loops share: per budget theta* and the least total regulation; per
    slot count the bound and each scheduler's cost +- se with its gap to the bound."""
    import numpy as np

    if not bool(dataset["channel_done"].values):
        return "channel: not computed"
    lines = [f"{'budget':>8} {'theta*':>9} {'regulation':>11}"]
    for budget, theta, total in zip(dataset.budget.values, dataset.channel_theta.values,
                                    dataset.channel_regulation.values):
        lines.append(f"{budget:>8.3g} {theta:>9.4g} {total:>11.5g}")
    policies = [printable(str(p)) for p in dataset.channel_policy.values]
    lines.append("")
    lines.append(f"{'slots':>8} {'bound':>9} " + " ".join(f"{p:>26}" for p in policies))
    cost, se = dataset.channel_cost.values, dataset.channel_cost_se.values
    for m, (slots, bound) in enumerate(zip(dataset.slots.values, dataset.channel_bound.values)):
        cells = []
        for p in range(len(policies)):
            # relative to a bound above 0; m >= N loops without loss have a bound of 0
            gap = f"{100 * (cost[m, p] - bound) / bound:+.0f}%" if bound > 0 else f"{cost[m, p] - bound:+.2g}"
            cells.append(f"{f'{cost[m, p]:.5g}+-{se[m, p]:.1e} ({gap})':>26}")
        lines.append(f"{slots:>8d} {bound:>9.5g} " + " ".join(cells))
    if "channel_joint" in dataset:
        lines.extend(joint_lines(dataset))
    return "\n".join(lines)


def joint_lines(dataset) -> list[str]:
    """The exact optimum of one slot (docs/model.md section 12), its law simulated, and each
    scheduler's gap to it at m = 1 beside its gap to the bound."""
    joint = float(dataset.channel_joint.values)
    lines = ["", f"joint optimum of one slot {joint:.5g} (its law simulated "
                 f"{float(dataset.channel_joint_cost.values):.5g}+-{float(dataset.channel_joint_se.values):.1e})"]
    slots = list(dataset.slots.values)
    if 1 not in slots:
        return lines
    m = slots.index(1)
    bound = float(dataset.channel_bound.values[m])
    cost, se = dataset.channel_cost.values[m], dataset.channel_cost_se.values[m]
    lines.append(f"{'m = 1':>8} {'cost':>22} {'over joint':>11} {'over bound':>11}")
    for p, policy in enumerate(dataset.channel_policy.values):
        over_bound = f"{100 * (cost[p] - bound) / bound:+.0f}%" if bound > 0 else f"{cost[p] - bound:+.2g}"
        lines.append(f"{printable(str(policy)):>8} {f'{cost[p]:.5g}+-{se[p]:.1e}':>22} "
                     f"{f'{100 * (cost[p] - joint) / joint:+.2f}%':>11} {over_bound:>11}")
    return lines


def command_example(args) -> None:
    """Print a bundled sweep file."""
    from service.config import EXAMPLES

    path = EXAMPLES / f"{args.name}.json"
    if not path.is_file():
        names = sorted(p.stem for p in EXAMPLES.glob("*.json"))
        raise UserError(f"example {args.name!r} not found; known: {', '.join(names)}")
    sys.stdout.write(path.read_text())


def command_serve(args) -> None:
    """Serve the REST API and the web page (an embedded LocalCluster unless given one), in
    ``--workers`` processes on one port."""
    from service.server import serve

    overrides = {name: value for name, value in (
        ("data", args.data), ("registry", args.registry), ("scheduler", args.scheduler),
        ("api_workers", args.workers), ("workers", args.dask_workers),
        ("max_running", args.max_running), ("allowed_hosts", args.allowed_hosts))
        if value is not None}
    settings = _settings(**overrides)
    from service.jobs import DataRootLock

    # Both here too, so that a root that cannot be used, or a second API on the root,
    # is said in one line before uvicorn starts. One process keeps the lock; several
    # take it among themselves (the first to start, then whoever outlives it).
    root = _data_root(settings.data, settings.registry_folder, flag="--data")
    name = str(root.root) if root.registry_dir == root.root else f"{root.root} (registry {root.registry_dir})"
    with DataRootLock(root.registry_dir, name):
        if settings.api_workers == 1:
            serve(settings, host=args.host, port=args.port, log_level=args.log_level)
            return
    serve(settings, host=args.host, port=args.port, log_level=args.log_level)


def _client(args):
    """A ``service.client.Client`` for ``--url`` and ``--token`` (else the environment's)."""
    from service.client import Client

    settings = _settings()
    url = args.url or settings.url
    if not url.startswith(("http://", "https://")):
        raise UserError(f"--url: not an http(s) URL: {url!r}")
    token = args.token
    if token is None and settings.token is not None:
        token = settings.token.get_secret_value()
    return Client(url, token=token or None)


def _sweep_id(text: str) -> str:
    try:
        return str(uuid.UUID(text))
    except ValueError:
        raise UserError(f"no sweep with id {text!r}: a sweep id is a UUID") from None


def _progress(record: dict) -> str:
    counts = record["progress"]
    return f"{counts['done']}/{counts['total']} cells done, {counts['failed']} failed"


def command_submit(args) -> None:
    """Submit a sweep file to the API; print its id (and with --wait, follow it)."""
    with _client(args) as client:
        try:
            sweep = client.submit(args.spec)
        except FileNotFoundError:
            raise UserError(f"{args.spec}: no such file") from None
        except IsADirectoryError:
            raise UserError(f"{args.spec}: a folder, not a sweep file") from None
        print(sweep.id, flush=True)
        if args.wait:
            record = sweep.wait(progress=not args.quiet, poll=args.poll)
            seconds = record.get("seconds")
            print(printable(f"sweep {sweep.id} {record['status']}: {_progress(record)}"
                            + (f", {seconds:.1f} s" if seconds is not None else "")), file=sys.stderr)


def command_status(args) -> None:
    """Print a sweep's status, progress, timings and errors."""
    with _client(args) as client:
        record = client.sweep(_sweep_id(args.id)).record
    if args.json:
        print(json.dumps(record, indent=1))
        return
    rows = [("id", record["id"]), ("name", record.get("name") or ""), ("status", record["status"]),
            ("progress", _progress(record)), ("created", record.get("created_at")),
            ("started", record.get("started_at")), ("finished", record.get("finished_at")),
            ("seconds", None if record.get("seconds") is None else f"{record['seconds']:.1f}")]
    for label, value in rows:
        print(f"{label:<9} {'' if value is None else printable(value)}")
    errors = record.get("errors") or []
    for error in errors[:10]:
        if isinstance(error, dict) and "error" in error:
            where = ", ".join(f"{key} {error[key]}" for key in ("system", "theta", "rate") if key in error)
            text = str(error["error"]).splitlines()[0] if error["error"] else ""
            print(printable(f"error     {where}: {text}" if where else f"error     {text}"))
        else:
            print(printable(f"error     {error}"))
    if len(errors) > 10:
        print(f"error     ... and {len(errors) - 10} more (--json shows all)")


def command_list(args) -> None:
    """List the API's sweeps, newest first."""
    with _client(args) as client:
        sweeps = client.sweeps(status=args.status, limit=args.limit, offset=args.offset)
    if args.json:
        print(json.dumps({"sweeps": [sweep.record for sweep in sweeps], "total": sweeps.total,
                          "limit": sweeps.limit, "offset": sweeps.offset}, indent=1))
        return
    print(f"{'id':<36} {'status':<9} {'done':>11} {'failed':>6} {'created':<20} name")
    for sweep in sweeps:
        record = sweep.record
        counts = record["progress"]
        created = (record.get("created_at") or "")[:19].replace("T", " ")
        print(printable(f"{record['id']:<36} {record['status']:<9} {counts['done']:>5}/{counts['total']:<5} "
                        f"{counts['failed']:>6} {created:<20} {record.get('name') or ''}"))
    shown = f"{sweeps.offset + 1}-{sweeps.offset + len(sweeps)}" if sweeps else "none"
    print(f"{shown} of {sweeps.total} sweeps", file=sys.stderr)


def command_cancel(args) -> None:
    """Cancel a queued or running sweep; with --purge also delete it and its data."""
    from service.client import Sweep

    sweep_id = _sweep_id(args.id)
    with _client(args) as client:
        sweep = Sweep(client, sweep_id)
        if args.purge:
            sweep.cancel(purge=True)
            print(f"purged {sweep_id}")
            return
        record = sweep.cancel()
    print(f"cancelled {record['id']} ({_progress(record)})")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="voi-sweep",
        description="Value-of-information scheduling sweeps: solve, simulate, serve.",
    )
    commands = parser.add_subparsers(dest="command", required=True)

    solve = commands.add_parser("solve", help="value iteration of every cell of a sweep file")
    solve.add_argument("spec", help="sweep file (JSON)")
    solve.add_argument("--json", action="store_true", help="print JSON records instead of a table")
    solve.add_argument("--quiet", action="store_true", help="no progress bar")
    solve.set_defaults(handler=command_solve)

    run = commands.add_parser("run", help="run a sweep here, into DIR/<name>.zarr with its plots")
    run.add_argument("spec", help="sweep file (JSON)")
    run.add_argument("--out", metavar="DIR|URL",
                     help="output folder or URL such as s3://bucket/prefix "
                          "(default: $VOI_SWEEP_DATA or ./voi-sweep-data)")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler (default: $DASK_SCHEDULER_ADDRESS, else an embedded LocalCluster)")
    run.add_argument("--workers", type=_positive, metavar="N", help="worker processes of the embedded cluster")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(handler=command_run)

    serve = commands.add_parser("serve", help="serve the REST API and the web page")
    serve.add_argument("--host", default="127.0.0.1",
                       help="address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)")
    serve.add_argument("--port", type=_port, default=8000, help="default 8000")
    serve.add_argument("--data", metavar="DIR|URL",
                       help="data root: a folder or a URL such as s3://bucket/prefix "
                            "(default: $VOI_SWEEP_DATA or ./voi-sweep-data)")
    serve.add_argument("--registry", metavar="DIR",
                       help="local folder of the job registry (default: $VOI_SWEEP_REGISTRY, else "
                            "the data folder, or ./voi-sweep-registry for a data root at a URL)")
    serve.add_argument("--scheduler", metavar="ADDRESS",
                       help="Dask scheduler (default: $DASK_SCHEDULER_ADDRESS, else an embedded LocalCluster)")
    serve.add_argument("--workers", type=_positive, metavar="N",
                       help="API processes on the one port: one coordinates the sweeps, every one "
                            "serves reads and takes submissions (default: $VOI_SWEEP_API_WORKERS or 1)")
    serve.add_argument("--dask-workers", type=_positive, metavar="N",
                       help="worker processes of the embedded cluster, started once for all the API "
                            "processes (default: $VOI_SWEEP_WORKERS, else one per core)")
    serve.add_argument("--max-running", type=_positive, metavar="N",
                       help="sweeps run at once (default: $VOI_SWEEP_MAX_RUNNING or 2)")
    serve.add_argument("--allowed-host", action="append", dest="allowed_hosts", metavar="NAME",
                       help="a Host name the API answers besides loopback, e.g. the name it is "
                            "reached by (repeat for more; default: $VOI_SWEEP_ALLOWED_HOSTS)")
    serve.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    serve.set_defaults(handler=command_serve)

    remote = argparse.ArgumentParser(add_help=False)
    remote.add_argument("--url", help="the API (default: $VOI_SWEEP_URL or http://127.0.0.1:8000)")
    remote.add_argument("--token", help="its bearer token (default: $VOI_SWEEP_TOKEN)")

    submit = commands.add_parser("submit", parents=[remote], help="submit a sweep file to the API; prints its id")
    submit.add_argument("spec", help="sweep file (JSON)")
    submit.add_argument("--wait", action="store_true",
                        help="follow it with a progress bar; exit 1 unless it succeeds")
    submit.add_argument("--poll", type=float, default=0.5, metavar="SECONDS",
                        help="with --wait: seconds between two looks (default 0.5)")
    submit.add_argument("--quiet", action="store_true", help="with --wait: no progress bar")
    submit.set_defaults(handler=command_submit)

    status = commands.add_parser("status", parents=[remote], help="a sweep's status, progress and errors")
    status.add_argument("id", help="the sweep's id")
    status.add_argument("--json", action="store_true", help="print the whole record as JSON")
    status.set_defaults(handler=command_status)

    listing = commands.add_parser("list", parents=[remote], help="the API's sweeps, newest first")
    listing.add_argument("--status", help="only sweeps with this status: queued, running, succeeded, "
                         "failed or cancelled")
    listing.add_argument("--limit", type=int, default=50, help="at most this many (default 50)")
    listing.add_argument("--offset", type=int, default=0, help="skip this many first")
    listing.add_argument("--json", action="store_true", help="print the page as JSON")
    listing.set_defaults(handler=command_list)

    cancel = commands.add_parser("cancel", parents=[remote], help="cancel a queued or running sweep")
    cancel.add_argument("id", help="the sweep's id")
    cancel.add_argument("--purge", action="store_true", help="also delete the sweep and its data")
    cancel.set_defaults(handler=command_cancel)

    example = commands.add_parser("example", help="print a bundled sweep file")
    example.add_argument("name", help="e.g. paper")
    example.set_defaults(handler=command_example)
    return parser


def _loaded(module: str, *names: str) -> tuple:
    """The classes ``names`` of ``module`` if it is loaded, else an empty tuple for each.

    No error can come from a module that never ran, and loading one only to compare with
    its classes (FastAPI for service.errors, httpx for service.client: 0.4 s) would slow
    the refusal of a bad file by ``run`` or ``solve``. ``isinstance(error, ())`` is False.
    """
    loaded = sys.modules.get(module)
    return tuple(getattr(loaded, name) if loaded else () for name in names)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.handler(args)
    except KeyboardInterrupt as error:
        print(str(error) if isinstance(error, Interrupted) else "voi-sweep: interrupted", file=sys.stderr)
        return 130
    except Exception as error:
        # imported here, on the error path only: the happy path of `example` stays light
        from storage.errors import StorageError
        from workers.errors import WorkersError

        ApiError, SweepFailed, Unauthorized = _loaded("service.client", "ApiError", "SweepFailed", "Unauthorized")
        (ServiceError,) = _loaded("service.errors", "ServiceError")

        if isinstance(error, SweepFailed):
            print(f"voi-sweep: error: {printable(error)}", file=sys.stderr)
            return 1
        if not isinstance(error, (UserError, WorkersError, StorageError, ServiceError, ApiError)):
            raise
        message = "; ".join(line.strip() for line in str(error).splitlines() if line.strip())
        if isinstance(error, Unauthorized):
            message += " (give it with --token or VOI_SWEEP_TOKEN)"
        print(f"voi-sweep: error: {printable(message or type(error).__name__)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
