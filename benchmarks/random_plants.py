"""The randomized robustness table of the 3-D and 4-D solver (tests/random_plants.py):
every plant at its two thetas, validated as a sweep file is, then solved; one row each, with
the outcome (solved, refused at validation, crashed) and the wall seconds.

    python benchmarks/random_plants.py --n 4 [--plants 0 5 7]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from random_plants import FOUR_PLANTS, THREE_PLANTS, outcome, random_plants  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=4, choices=(3, 4))
    parser.add_argument("--plants", type=int, nargs="*", help="their indices (all by default)")
    args = parser.parse_args()
    plants = random_plants(args.n, FOUR_PLANTS if args.n == 4 else THREE_PLANTS)
    counts = {}
    print("| plant | theta | outcome | s | figures |\n|---|---|---|---|---|", flush=True)
    for plant in plants:
        if args.plants and plant.index not in args.plants:
            continue
        for scale in plant.thetas:
            result = outcome(plant, scale)
            counts[result.kind] = counts.get(result.kind, 0) + 1
            print(result.row(), flush=True)
    print("\n" + ", ".join(f"{kind}: {count}" for kind, count in sorted(counts.items())), flush=True)


if __name__ == "__main__":
    main()
