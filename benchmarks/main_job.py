"""The main job, `voi-sweep run examples/paper.json`, here against a baseline checkout.

    python benchmarks/main_job.py --baseline /path/to/other/.venv/bin/voi-sweep [--rounds 1]

Runs the main job with this checkout's `voi-sweep` and with the baseline's, alternately
(round by round, so both see the same load on a shared machine), each into a fresh
folder, and prints:

* the wall time of every run, as `time` measures the whole process (cluster start,
  cells, plots), and the CPU time of its process tree (the Dask workers included),
  which depends less on what else runs on a shared machine; the medians and ratios;
* the stored standard errors, cost_se and cl_psi_se, new against baseline per policy
  (the largest ratio over theta);
* each law's cost against J_opt in standard errors, per theta for voi (the target:
  within 3) and the lowest over theta for the others (the target: above -3).
"""
from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "paper.json"


def run(command: str, out: Path) -> tuple[float, float]:
    """Wall seconds, and CPU seconds of the whole process tree (the Dask workers included)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run([command, "run", str(SPEC), "--out", str(out)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="the baseline's voi-sweep executable")
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    new_command = str(Path(sys.executable).with_name("voi-sweep"))
    times = {"new": [], "baseline": []}
    cpu = {"new": [], "baseline": []}
    with tempfile.TemporaryDirectory() as folder:
        stores = {}
        for round_ in range(args.rounds):
            for name, command in (("baseline", args.baseline), ("new", new_command)):
                out = Path(folder) / f"{name}-{round_}"
                wall, seconds = run(command, out)
                times[name].append(wall)
                cpu[name].append(seconds)
                stores[name] = out / "paper-example.zarr"
                print(f"round {round_ + 1}, {name}: {wall:.1f} s wall, {seconds:.1f} s CPU", flush=True)
        new, old = (xr.open_zarr(stores[name]).load() for name in ("new", "baseline"))

    for label, figures in (("wall", times), ("CPU of the process tree", cpu)):
        medians = {name: statistics.median(values) for name, values in figures.items()}
        print(f"\n{label}, median of {args.rounds}: new {medians['new']:.1f} s, baseline "
              f"{medians['baseline']:.1f} s, ratio {medians['new'] / medians['baseline']:.2f}", end="")
    print()
    print("\nlargest ratio over theta of new / baseline standard error:")
    for policy in new.policy.values:
        ratios = {name: float(np.nanmax(new[name].sel(policy=policy) / old[name].sel(policy=policy)))
                  for name in ("cost_se", "cl_psi_se")}
        print(f"  {policy:<10} cost_se {ratios['cost_se']:.3f}   cl_psi_se {ratios['cl_psi_se']:.3f}"
              + ("   (periodic is exact now: cost_se 0)" if policy == "periodic" else ""))
    print("\n(cost - J_opt) / cost_se: voi at each theta, new [baseline]:")
    for name, dataset in (("new", new), ("baseline", old)):
        z = ((dataset.cost - dataset.J_opt) / dataset.cost_se).isel(system=0)
        print(f"  {name:<8}", " ".join(f"{value:+.1f}" for value in z.sel(policy="voi").values))
        others = [p for p in dataset.policy.values if p not in ("voi", "periodic")]
        print(f"  {'':<8} lowest of the others:",
              ", ".join(f"{p} {float(z.sel(policy=p).min()):+.1f}" for p in others))


if __name__ == "__main__":
    main()
