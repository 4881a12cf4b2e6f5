"""The randomized robustness table of the solver (tests/random_plants.py): every plant at
its two thetas, validated as a sweep file is, then solved; one row each, with the outcome
(solved, refused at validation, crashed) and the wall seconds. ``--thirty``: the issue's
thirty plants of one to four states at theta = 0.5 tr(M Xi). Run it with another checkout's
interpreter (/work/base/.venv/bin/python) for that checkout's solver.

    python benchmarks/random_plants.py --n 4 [--plants 0 5 7]
    python benchmarks/random_plants.py --thirty
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from random_plants import FOUR_PLANTS, THREE_PLANTS, outcome, random_plants, thirty_plants  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=4, choices=(1, 2, 3, 4))
    parser.add_argument("--plants", type=int, nargs="*", help="their indices (all by default)")
    parser.add_argument("--thirty", action="store_true", help="the thirty plants of n = 1 to 4")
    args = parser.parse_args()
    if args.thirty:
        cases = [(plant, (scale,)) for plant, scale in thirty_plants()]
    else:
        cases = [(plant, plant.thetas) for plant in random_plants(args.n, FOUR_PLANTS if args.n == 4 else THREE_PLANTS)]
    counts = {}
    print("| plant | theta | outcome | s | figures |\n|---|---|---|---|---|", flush=True)
    for number, (plant, scales) in enumerate(cases):
        if args.plants and (number if args.thirty else plant.index) not in args.plants:
            continue
        for scale in scales:
            result = outcome(plant, scale)
            counts[result.kind] = counts.get(result.kind, 0) + 1
            print(result.row(), flush=True)
    print("\n" + ", ".join(f"{kind}: {count}" for kind, count in sorted(counts.items())), flush=True)


if __name__ == "__main__":
    main()
