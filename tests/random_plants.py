"""Random plants for the robustness tests of the solver (tests/test_random_plants.py,
benchmarks/random_plants.py): drawn from a fixed seed, each with two thetas, covering stable and
unstable plants, real, complex and nearly parallel eigenvectors, correlated and singular noise
whose eigenvalues spread over 1e-4 to 1e1, C = I and fewer outputs; of one to four states.
``thirty_plants``: the issue's thirty, n = 1 to 4 in turn, each at theta = 0.5 tr(M Xi).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

SEED = 26
FOUR_PLANTS = 40
THREE_PLANTS = 20
EIGENVECTORS = ("real", "complex", "parallel", "mixed")


@dataclass(frozen=True)
class RandomPlant:
    index: int
    n: int
    eigenvectors: str  # real, complex (pairs), parallel (two nearly parallel real ones), mixed
    radius: float  # the spectral radius of A
    outputs: int  # p; C = I when p = n
    noise: str  # "correlated" or "singular" (W of rank n - 1)
    spread: tuple  # the least and largest nonzero eigenvalue of W and V together
    thetas: tuple  # in units of tr(M Xi)
    plant: object

    def describe(self) -> str:
        return (f"#{self.index} n={self.n} {self.eigenvectors} rho={self.radius:.2f} p={self.outputs} {self.noise} "
                f"noise {self.spread[0]:.0e}..{self.spread[1]:.0e}")


def _rotation(rng, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))


def _covariance(rng, size: int, eigenvalues) -> np.ndarray:
    rotation = _rotation(rng, size)
    covariance = (rotation * np.asarray(eigenvalues, dtype=float)) @ rotation.T
    return (covariance + covariance.T) / 2


def _dynamics(rng, n: int, kind: str, radius: float) -> np.ndarray:
    """A = S J S^-1 with J real (block) diagonal of spectral radius ``radius``."""
    blocks = []
    if kind in ("complex", "mixed"):
        pairs = n // 2 if kind == "complex" else 1
        for _ in range(pairs):
            modulus, angle = rng.uniform(0.3, 1.0) * radius, rng.uniform(0.1, 2.5)
            blocks.append(modulus * np.array([[math.cos(angle), -math.sin(angle)],
                                              [math.sin(angle), math.cos(angle)]]))
    reals = n - 2 * len(blocks)
    values = rng.uniform(-1.0, 1.0, reals) * radius
    if kind == "parallel":  # two nearly equal eigenvalues, with nearly parallel eigenvectors below
        values[1] = values[0] + 1e-3 * math.copysign(1.0, values[0])
    for value in values:
        blocks.append(np.array([[value]]))
    J = np.zeros((n, n))
    start = 0
    for block in blocks:
        J[start:start + len(block), start:start + len(block)] = block
        start += len(block)
    J *= radius / max(np.abs(np.linalg.eigvals(J)).max(), 1e-12)  # the largest modulus is the radius
    S = rng.standard_normal((n, n))
    if kind == "parallel":
        S[:, len(blocks) - reals + 1] = S[:, len(blocks) - reals] + 0.05 * rng.standard_normal(n)
    S /= np.linalg.norm(S, axis=0)
    return S @ J @ np.linalg.inv(S)


def random_plants(n: int, count: int, seed: int = SEED) -> list[RandomPlant]:
    """``count`` plants of ``n`` states, the same for the same seed."""
    from workers.model import Plant

    plants = []
    for index in range(count):
        rng = np.random.default_rng([seed, n, index])
        kind = EIGENVECTORS[index % len(EIGENVECTORS)]
        if n == 1:
            kind = "real"
        elif n == 2 and kind == "mixed":
            kind = "complex"
        elif n == 3 and kind == "complex":
            kind = "mixed"
        radius = float(rng.uniform(0.5, 1.3))
        A = _dynamics(rng, n, kind, radius)
        m = int(rng.integers(1, n + 1))
        B = rng.standard_normal((n, m))
        p = n if index % 3 != 2 or n == 1 else int(rng.integers(1, n))
        C = np.eye(n) if p == n else rng.standard_normal((p, n))
        # noise eigenvalues log-uniform on [1e-4, 1e1], the extremes drawn in every third plant
        low, high = (1e-4, 1e1) if index % 3 == 0 else sorted(10 ** rng.uniform(-4, 1, 2))
        spread = lambda size: np.exp(rng.uniform(math.log(low), math.log(high), size))  # noqa: E731
        w = spread(n)
        w[0], w[-1] = low, high
        singular = index % 5 == 1
        if singular:
            w[int(rng.integers(0, n))] = 0.0
        W = _covariance(rng, n, w)
        V = _covariance(rng, p, spread(p))
        thetas = (float(10 ** rng.uniform(-2, -0.5)), float(10 ** rng.uniform(-0.5, 1)))
        plant = Plant(A=A, B=B, C=C, W=W, V=V, Q=np.eye(n), R=np.eye(m))
        plants.append(RandomPlant(index, n, kind, radius, p, "singular" if singular else "correlated",
                                  (low, high), thetas, plant))
    return plants


def thirty_plants(seed: int = SEED) -> list[tuple]:
    """(plant, theta in units of tr(M Xi)): n = 1, 2, 3, 4, 1, ... for thirty plants, at 0.5."""
    drawn = {n: random_plants(n, 8, seed) for n in (1, 2, 3, 4)}
    return [(drawn[1 + index % 4][index // 4], 0.5) for index in range(30)]


@dataclass
class Outcome:
    plant: RandomPlant
    theta_scale: float  # theta / tr(M Xi)
    theta: float = math.nan
    kind: str = ""  # "solved", "refused" (at validation, in the user's terms), or "crashed"
    detail: str = ""
    seconds: float = 0.0
    solution: object = None

    def row(self) -> str:
        s = self.solution
        figures = ""
        if s is not None:
            figures = (f"J* {s.J:.6g} [{s.J_low:.6g}, {s.J_high:.6g}] it {s.iterations} grid "
                       f"{'x'.join(str(k) for k in s.points_per_dim)} resolved {s.resolved} edge {s.edge_mass:.1e}")
        return (f"| {self.plant.describe()} | {self.theta_scale:.3g} tr(M Xi) = {self.theta:.3g} | {self.kind} | "
                f"{self.seconds:.1f} | {figures or self.detail} |")


def outcome(plant: RandomPlant, theta_scale: float, **solve_options) -> Outcome:
    """Validate the plant and theta as a sweep file does, then solve: the refusals a user sees
    (``WorkersError`` from ``derive`` or ``least_grid``, a grid over the memory limit), or the
    solution; anything else raised is a crash."""
    from workers.errors import WorkersError
    from workers.model import derive
    from workers.problem import Problem
    from workers.value_iteration import MAX_MEMORY_BYTES, least_grid, solve

    result = Outcome(plant, theta_scale)
    started = time.perf_counter()
    try:
        try:
            model = derive(plant.plant)
            result.theta = theta = float(theta_scale * np.trace(model.M @ model.Xi))
            grid = least_grid(model, theta)
        except WorkersError as error:
            result.kind, result.detail = "refused", str(error)
            return result
        if grid.bytes > MAX_MEMORY_BYTES:
            result.kind, result.detail = "refused", grid.refusal(MAX_MEMORY_BYTES)
            return result
        result.solution = solve(Problem(model, theta), **solve_options)
        result.kind = "solved"
    except Exception as error:  # noqa: BLE001: every other exception is the crash the test counts
        result.kind, result.detail = "crashed", f"{type(error).__name__}: {error}"
    finally:
        result.seconds = time.perf_counter() - started
    return result
