"""The joint law of two scalar loops on one slot, drawn (docs/model.md section 12).

    python benchmarks/joint_figure.py [--out docs/img/joint-law.png]

Two scalar loops (a = 1.2 of tests/systems.py and a stable a = 0.9 with twice the process
noise): the joint law on the plane (e1, e2) in noise standard deviations, at theta = 0
(one free slot, used every step) and at a price theta > 0 (where nobody sends near
e = 0), with the switching curves of voi_index (VoI_1(e1) = VoI_2(e2) at theta*(1)) and
largest_error (e1'W1 e1 = e2'W2 e2) over it.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.systems import scalar_plant  # noqa: E402
from workers.channel import BudgetSolver, extended_voi  # noqa: E402
from workers.joint import solve_joint  # noqa: E402
from workers.model import Plant, derive  # noqa: E402
from workers.problem import Problem  # noqa: E402

PRICED = 0.05


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=str(ROOT / "docs" / "img" / "joint-law.png"))
    args = parser.parse_args()
    problems = [Problem(derive(scalar_plant()), 1.0),
                Problem(derive(Plant(A=0.9, B=1.0, C=1.0, W=0.02, V=0.01, Q=1.0, R=1.0)), 1.0)]
    sd = [float(np.sqrt(p.model.Xi[0, 0])) for p in problems]
    bound = BudgetSolver(problems).solve(1.0)
    s1 = np.linspace(-6, 6, 481)
    s2 = np.linspace(-6, 6, 481)
    E1, E2 = np.meshgrid(s1 * sd[0], s2 * sd[1], indexing="ij")
    voi = [extended_voi(solution, grid[..., None]) for solution, grid in zip(bound.solutions, (E1, E2))]
    weights = [float(p.weight[0, 0]) for p in problems]
    figure, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    colours = ListedColormap(["0.92", "#4c72b0", "#dd8452"])
    for ax, theta in zip(axes, (0.0, PRICED)):
        joint = solve_joint(problems, theta)
        law = joint.policy(E1[..., None], E2[..., None])
        ax.pcolormesh(s1, s2, law.T, cmap=colours, vmin=0, vmax=2, shading="auto", rasterized=True)
        ax.contour(s1, s2, (voi[0] - voi[1]).T, levels=[0], colors="k", linewidths=1.2)
        ax.contour(s1, s2, (weights[0] * E1**2 - weights[1] * E2**2).T, levels=[0], colors="k",
                   linestyles=":", linewidths=1.2)
        ax.set_title(f"θ = {theta:g}: J_joint = {joint.J:.5g}, rates {joint.rates[0]:.3f} / {joint.rates[1]:.3f}"
                     + (f", nobody {joint.idle:.3f}" if theta else ""), fontsize=9)
        ax.set_xlabel("e1 / sd(xi1)   (loop 1: a = 1.2)")
        ax.set_ylabel("e2 / sd(xi2)   (loop 2: a = 0.9)")
        ax.set_aspect("equal")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in ("#4c72b0", "#dd8452", "0.92")]
    handles += [plt.Line2D([], [], color="k"), plt.Line2D([], [], color="k", linestyle=":")]
    axes[1].legend(handles, ["loop 1 sends", "loop 2 sends", "nobody sends", "voi_index's switch at θ*(1)",
                             "largest_error's switch"], fontsize=8, loc="lower right")
    figure.suptitle("The joint law of two scalar loops on one slot (docs/model.md section 12)")
    figure.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
