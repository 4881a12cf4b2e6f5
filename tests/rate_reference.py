"""An independent 1-D reference for the rate and the regulation of a threshold law
(docs/model.md section 11), written from the model alone: nothing here imports the
code under test.

The law "attempt when |e| >= k" on e[k+1] = (1 - delta gamma) a e + xi, xi ~ N(0, std^2),
gamma ~ Bernoulli(1 - loss), stage cost (1 - delta gamma) weight e^2. Its stationary
density pi solves a Fredholm equation of the second kind,

    pi(y) = int pi(e) [(1 - (1 - loss) s(e)) p(y | a e) + (1 - loss) s(e) phi(y)] de,

with s(e) = 1{|e| >= k} and p(y | m) the N(m, std^2) density; without loss it lives on
the no-send interval [-k, k] and the points that restart (the renewal equations of the
expected cycle length and cycle distortion in another form). Nystrom's method with
Gauss-Legendre nodes on [-reach, -k], [-k, k] and [k, reach] (the integrands jump at
+-k only, so each piece converges spectrally) gives it; the mass beyond +-reach is
dropped (negligible where loss a^2 < 1 and reach is large).
"""
import math

import numpy as np


def threshold_law(a: float, weight: float, std: float, k: float, *, loss: float = 0.0, nodes: int = 80,
                  reach: float = 40.0) -> tuple:
    """(rate, regulation) of the law "attempt when |e| >= k": the stationary attempt rate
    and the average of (1 - delta gamma) weight e^2. ``reach`` is in units of ``std``."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    pieces = [(-k, k)] if loss == 0 else [(-reach * std, -k), (-k, k), (k, reach * std)]
    pieces = [(low, high) for low, high in pieces if high > low]
    points = np.concatenate([(high - low) / 2 * x + (high + low) / 2 for low, high in pieces])
    weights = np.concatenate([(high - low) / 2 * w for low, high in pieces])
    send = (np.abs(points) >= k).astype(float)

    def density(y, mean):
        return np.exp(-0.5 * ((y - mean) / std) ** 2) / (std * math.sqrt(2 * math.pi))

    # the state after a step: moved (a e + xi) or restarted (xi); without loss the mass
    # beyond the interval sends at once, kept as one restart mass
    moving = 1.0 - (1.0 - loss) * send
    kernel = density(points[:, None], a * points[None, :]) * weights[None, :]  # y_i from e_j
    restart_density = density(points, 0.0)
    # unknowns: pi at the nodes (as a density) and, without loss, the mass m that lands
    # beyond [-k, k] (it attempts, is delivered, and restarts)
    if loss == 0:
        size = points.size
        matrix = np.zeros((size + 1, size + 1))
        matrix[:size, :size] = kernel * moving[None, :]
        landed_out = 1.0 - (kernel * moving[None, :]).sum(axis=0)  # mass from e_j that leaves [-k, k]
        matrix[size, :size] = landed_out
        # restarts: from the attempting nodes (none inside) and from the mass beyond
        matrix[:size, size] = restart_density
        matrix[:size, :size] += np.outer(restart_density, (1 - loss) * send * weights)
        values, vectors = np.linalg.eig(matrix)
        stationary = np.real(vectors[:, np.argmin(np.abs(values - 1))])
        total = stationary[:size] @ weights + stationary[size]
        stationary = stationary / total
        inside = stationary[:size]
        rate = float(stationary[size])
        regulation = float(np.sum(inside * weights * weight * points**2))
        return rate, regulation
    matrix = kernel * moving[None, :] + np.outer(restart_density, (1 - loss) * send * weights)
    values, vectors = np.linalg.eig(matrix)
    stationary = np.real(vectors[:, np.argmin(np.abs(values - 1))])
    stationary = stationary / (stationary @ weights)
    rate = float(np.sum(stationary * weights * send))
    regulation = float(np.sum(stationary * weights * moving * weight * points**2))
    return rate, regulation
