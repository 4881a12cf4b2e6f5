"""The ``voi-sweep`` command line (SPEC.md, "Command line").

User errors (a bad sweep file, a refused grid, an unreachable server) print one line
and exit with status 2; nothing prints a traceback for them.
"""
from __future__ import annotations

import os

# One BLAS thread per process: the solver's matrices are small, and on a shared
# machine threads only contend (measured: 5-10x slower with two threads under load).
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


class UserError(Exception):
    """An error the user can fix; printed as one line."""


def _load(path: str):
    from workers.spec import load_spec

    try:
        return load_spec(Path(path))
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None


def command_solve(args) -> None:
    """Solve the value iteration of every (system, theta) cell and print a table."""
    from tqdm import tqdm

    from workers.model import derive
    from workers.value_iteration import solve

    spec = _load(args.spec)
    settings = spec.value_iteration
    thetas = spec.thetas
    rows = []
    with tqdm(total=len(spec.systems) * len(thetas), desc="solve", unit="cell",
              disable=args.quiet, file=sys.stderr) as bar:
        for system in spec.systems:
            model = derive(system.plant)
            for theta in thetas:
                started = time.perf_counter()
                solution = solve(
                    model, float(theta), delay=spec.delay, points_per_dim=settings.points_per_dim,
                    half_width=settings.half_width, tol=settings.tol, max_iter=settings.max_iter,
                )
                rows.append((system.label, solution, time.perf_counter() - started))
                bar.update()
    if args.json:
        print(json.dumps([_solution_record(label, s, t) for label, s, t in rows], indent=1))
        return
    print(f"{'system':<12} {'theta':>8} {'J*':>10} {'bracket width':>13} {'iter':>5} {'conv':>4} "
          f"{'eta_low':>9} {'eta_high':>9} {'edge mass':>9} {'grid':>11} {'time s':>7}")
    for label, solution, seconds in rows:
        grid = "x".join(str(k) for k in solution.points_per_dim)
        print(f"{label:<12} {solution.theta:>8.4g} {solution.J:>10.6f} "
              f"{solution.J_high - solution.J_low:>13.1e} {solution.iterations:>5} "
              f"{'yes' if solution.converged else 'NO':>4} {solution.eta_low:>9.4f} "
              f"{solution.eta_high:>9.4f} {solution.edge_mass:>9.1e} {grid:>11} {seconds:>7.3f}")


def _solution_record(label, solution, seconds) -> dict:
    return dict(
        system=label, theta=solution.theta, J=solution.J, J_low=solution.J_low,
        J_high=solution.J_high, iterations=solution.iterations, converged=solution.converged,
        eta_low=solution.eta_low, eta_high=solution.eta_high, edge_mass=solution.edge_mass,
        points_per_dim=list(solution.points_per_dim), seconds=seconds,
    )


def _slug(name: str) -> str:
    slug = "".join(c if c.isalnum() or c in "-_." else "-" for c in name.strip()).strip("-.")
    return slug or "sweep"


def command_run(args) -> None:
    """Run a sweep here (embedded LocalCluster unless an address is given)."""
    import threading

    from tqdm import tqdm

    from storage import ZarrStore
    from service.config import Settings
    from service.coordinator import run

    settings = Settings()
    spec = _load(args.spec)
    out = Path(args.out) if args.out else settings.data
    out.mkdir(parents=True, exist_ok=True)
    name = _slug(spec.name or Path(args.spec).stem)
    store = ZarrStore(out / f"{name}.zarr")
    if store.exists():
        print(f"resuming {store.path}", file=sys.stderr)
    cancel = threading.Event()
    bar = tqdm(total=len(spec.systems) * len(spec.thetas), desc=name, unit="cell",
               disable=args.quiet, file=sys.stderr)

    def progress(done, total, failed):
        bar.n = done + failed
        bar.set_postfix(failed=failed, refresh=False)
        bar.refresh()

    try:
        outcome = run(spec, store, progress=progress, cancel=cancel,
                      scheduler=args.scheduler or settings.scheduler,
                      workers=args.workers or settings.workers)
    except KeyboardInterrupt:
        cancel.set()
        raise
    finally:
        bar.close()
    dataset = store.open()
    from service.plots import KINDS, save_plot

    for kind in KINDS:
        save_plot(dataset, kind, out / f"{name}-{kind}.png")
    print(summary_table(dataset))
    print(f"\n{outcome.done}/{outcome.total} cells done, {outcome.failed} failed, "
          f"{outcome.seconds:.1f} s wall, {outcome.compute_seconds:.1f} s of cell compute; "
          f"store {store.path}; plots {out}/{name}-{{{','.join(KINDS)}}}.png")
    for error in outcome.errors[:10]:
        print(f"  failed: system {error['system']}, theta {error['theta']:.4g}: {error['error']}")
    if outcome.status != "succeeded":
        raise UserError(f"sweep {outcome.status}: {outcome.failed} cells failed")


def summary_table(dataset) -> str:
    """Per system and theta: J*, and each policy's cost with its standard error."""
    policies = [str(p) for p in dataset.policy.values]
    lines = [f"{'system':<12} {'theta':>7} {'J*':>9} " + " ".join(f"{p:>16}" for p in policies)]
    J = dataset.J_opt.values
    cost, se = dataset.cost.values, dataset.cost_se.values
    for s, label in enumerate(dataset.system.values):
        for t, theta in enumerate(dataset.theta.values):
            cells = " ".join(f"{cost[s, t, p]:>9.5f}+-{se[s, t, p]:<6.1e}" for p in range(len(policies)))
            lines.append(f"{str(label):<12} {theta:>7.3f} {J[s, t]:>9.5f} {cells}")
    return "\n".join(lines)


def command_example(args) -> None:
    """Print a bundled sweep file."""
    path = EXAMPLES / f"{args.name}.json"
    if not path.is_file():
        names = sorted(p.stem for p in EXAMPLES.glob("*.json"))
        raise UserError(f"example {args.name!r} not found; known: {', '.join(names)}")
    sys.stdout.write(path.read_text())


def command_serve(args) -> None:
    """Serve the REST API and the web page (an embedded LocalCluster unless given one)."""
    import uvicorn

    from service.app import create_app
    from service.config import Settings

    overrides = {name: value for name, value in (
        ("data", args.data), ("scheduler", args.scheduler), ("workers", args.workers),
        ("max_running", args.max_running)) if value is not None}
    settings = Settings(**overrides)
    uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level=args.log_level)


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
    run.add_argument("--out", metavar="DIR", help="output folder (default: $VOI_SWEEP_DATA or ./voi-sweep-data)")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler (default: $DASK_SCHEDULER_ADDRESS, else an embedded LocalCluster)")
    run.add_argument("--workers", type=int, metavar="N", help="worker processes of the embedded cluster")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(handler=command_run)

    serve = commands.add_parser("serve", help="serve the REST API and the web page")
    serve.add_argument("--host", default="127.0.0.1",
                       help="address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)")
    serve.add_argument("--port", type=int, default=8000, help="default 8000")
    serve.add_argument("--data", metavar="DIR", help="data root (default: $VOI_SWEEP_DATA or ./voi-sweep-data)")
    serve.add_argument("--scheduler", metavar="ADDRESS",
                       help="Dask scheduler (default: $DASK_SCHEDULER_ADDRESS, else an embedded LocalCluster)")
    serve.add_argument("--workers", type=int, metavar="N", help="worker processes of the embedded cluster")
    serve.add_argument("--max-running", type=int, metavar="N",
                       help="sweeps run at once (default: $VOI_SWEEP_MAX_RUNNING or 2)")
    serve.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    serve.set_defaults(handler=command_serve)

    example = commands.add_parser("example", help="print a bundled sweep file")
    example.add_argument("name", help="e.g. paper")
    example.set_defaults(handler=command_example)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.handler(args)
    except (UserError, ValueError) as error:
        # ValueError covers every refusal of the sweep file, the plant and the solver.
        print(f"voi-sweep: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("voi-sweep: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
