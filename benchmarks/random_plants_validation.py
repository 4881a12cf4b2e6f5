"""The thirty plants of tests/random_plants.py as the sweep file's check sees them, without
solving: each one's least grid (``least_grid``) and whether it fits the memory limit. Fast,
so it runs against another checkout's solver as well (the before of a change):

    python benchmarks/random_plants_validation.py
    /work/base/.venv/bin/python benchmarks/random_plants_validation.py
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from random_plants import thirty_plants  # noqa: E402


def main():
    from workers.errors import WorkersError
    from workers.model import derive
    from workers.value_iteration import MAX_MEMORY_BYTES, least_grid

    import workers
    print(f"solver: {Path(workers.__file__).resolve().parents[1]}\n")
    print("| # | plant | theta | fits | least grid |\n|---|---|---|---|---|")
    refused = 0
    for number, (plant, scale) in enumerate(thirty_plants()):
        try:
            model = derive(plant.plant)
            theta = float(scale * np.trace(model.M @ model.Xi))
            grid = least_grid(model, theta)
        except WorkersError as error:
            print(f"| {number} | {plant.describe()} | | refused | {error} |")
            refused += 1
            continue
        fits = grid.bytes <= MAX_MEMORY_BYTES
        refused += not fits
        print(f"| {number} | {plant.describe()} | {theta:.3g} | {'yes' if fits else 'NO'} | {grid.describe()} |")
    print(f"\nrefused at validation: {refused} of 30")


if __name__ == "__main__":
    main()
