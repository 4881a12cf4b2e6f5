"""An independent 1-D reference for the rate and the regulation of a threshold law
(docs/model.md section 11), written from the model alone: nothing here imports the
code under test.

The law "attempt when |e| >= k" on e[k+1] = (1 - delta gamma) a e + xi, xi ~ N(0, std^2),
gamma ~ Bernoulli(1 - loss), stage cost theta delta + (1 - delta gamma) weight e^2. A
renewal cycle starts at e = xi after a delivered packet and ends at the next delivery.
From a state e, the cycle's expected remaining length L(e), attempts N(e) and
distortion D(e) solve Fredholm equations of the second kind,

    L(e) = 1      + c(e) int L(y) p(y | a e) dy,
    N(e) = s(e)   + c(e) int N(y) p(y | a e) dy,
    D(e) = c(e) weight e^2 + c(e) int D(y) p(y | a e) dy,

with s(e) = 1{|e| >= k}, c(e) = 1 - (1 - loss) s(e) the chance that the cycle goes on,
and p(y | m) the N(m, std^2) density. Without loss c = 0 where the law sends, so the
equations live on the no-send interval [-k, k] (L = N = 1, D = 0 beyond it; the peers'
renewal equations, Chakravorty and Mahajan, IEEE TAC 2017). With loss they live on the
line, cut at +-reach. The renewal-reward theorem gives

    rate = E N(xi) / E L(xi),     regulation = E D(xi) / E L(xi).

Nystrom's method: composite Gauss-Legendre panels, at most ``panel`` sd wide, with
breaks at +-k (the unknowns jump there only, so each panel converges spectrally); the
integrals of the constants beyond [-k, k] in closed form (the normal's CDF).
"""
import math

import numpy as np
from scipy.special import ndtr as _normal_cdf


def _panels(low: float, high: float, width: float, order: int) -> tuple:
    """Gauss-Legendre nodes and weights on [low, high] in panels of at most ``width``."""
    if high <= low:
        return np.zeros(0), np.zeros(0)
    count = max(1, math.ceil((high - low) / width))
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(low, high, count + 1)
    half, middle = np.diff(edges) / 2, (edges[1:] + edges[:-1]) / 2
    return (middle[:, None] + half[:, None] * x[None, :]).ravel(), (half[:, None] * w[None, :]).ravel()


def threshold_law(a: float, weight: float, std: float, k: float, *, loss: float = 0.0, panel: float = 0.5,
                  order: int = 8, reach: float = 40.0) -> tuple:
    """(rate, regulation) of the law "attempt when |e| >= k": the stationary attempt rate
    and the average of (1 - delta gamma) weight e^2. ``panel`` and ``reach`` are in units
    of ``std``."""
    pieces = [(-k, k)] if loss == 0 else [(-reach * std - k, -k), (-k, k), (k, reach * std + k)]
    nodes, weights = zip(*(_panels(low, high, panel * std, order) for low, high in pieces))
    points, weights = np.concatenate(nodes), np.concatenate(weights)
    send = (np.abs(points) >= k).astype(float)
    if loss == 0:
        send[:] = 0.0  # the nodes are inside the no-send interval (its ends are not nodes)
    going_on = 1.0 - (1.0 - loss) * send

    def density(y, mean):
        return np.exp(-0.5 * ((y - mean) / std) ** 2) / (std * math.sqrt(2 * math.pi))

    moved = a * points
    kernel = density(points[None, :], moved[:, None]) * weights[None, :]  # row e_i, column y_j
    system = np.eye(points.size) - going_on[:, None] * kernel
    if loss == 0:
        # beyond [-k, k] the cycle ends at once: L = N = 1 there, D = 0
        beyond = 1.0 - (_normal_cdf((k - moved) / std) - _normal_cdf((-k - moved) / std))
        length = np.linalg.solve(system, 1.0 + beyond)
        attempts = np.linalg.solve(system, beyond)
        restart_beyond = 1.0 - (_normal_cdf(k / std) - _normal_cdf(-k / std))
    else:
        length = np.linalg.solve(system, np.ones(points.size))
        attempts = np.linalg.solve(system, send)
        restart_beyond = 0.0
    distortion = np.linalg.solve(system, going_on * weight * points**2)
    restart = density(points, 0.0) * weights
    cycle = restart @ length + restart_beyond
    return float((restart @ attempts + restart_beyond) / cycle), float(restart @ distortion / cycle)


def optimal_threshold(a: float, weight: float, std: float, theta: float, *, loss: float = 0.0, low: float = 1e-3,
                      high: float | None = None, tol: float = 1e-9, n: int | None = None) -> tuple:
    """(k, rate, regulation, cost) of the best symmetric threshold law at price ``theta``:
    the cost theta rate + regulation minimised over k by golden-section search (in 1-D
    the optimal law is a symmetric threshold law, docs/model.md section 11). ``n``: of the
    n-dimensional isotropic plant's radial laws instead (``radial_threshold_law``; its
    optimal law is one, as VoI depends on |e| only), without loss."""
    high = high if high is not None else 12.0 * std

    def law(k):
        if n is None:
            return threshold_law(a, weight, std, k, loss=loss)
        return radial_threshold_law(n, a, weight, std, k)

    def cost(k):
        rate, regulation = law(k)
        return theta * rate + regulation

    golden = (math.sqrt(5) - 1) / 2
    left, right = high - golden * (high - low), low + golden * (high - low)
    f_left, f_right = cost(left), cost(right)
    while high - low > tol * max(1.0, high):
        if f_left < f_right:
            high, right, f_right = right, left, f_left
            left = high - golden * (high - low)
            f_left = cost(left)
        else:
            low, left, f_left = left, right, f_right
            right = low + golden * (high - low)
            f_right = cost(right)
    k = (low + high) / 2
    rate, regulation = law(k)
    return k, rate, regulation, theta * rate + regulation


def radial_threshold_law(n: int, a: float, weight: float, std: float, k: float, *, panel: float = 0.25,
                         order: int = 12) -> tuple:
    """(rate, regulation) of the law "attempt when |e| >= k" on the isotropic plant
    e[k+1] = (1 - delta) a e + xi, xi ~ N(0, std^2 I_n), stage cost weight |e|^2 (no
    loss; docs/model.md section 10): the renewal equations of ``threshold_law`` in the
    radius r = |e|, whose next radius has |a r u + xi|^2 / std^2 noncentral chi-square
    with n degrees of freedom and noncentrality (a r / std)^2 whatever the unit vector
    u. They live on the no-send interval [0, k]; the radius's density is smooth there
    (as r^(n-1) at 0), so Gauss-Legendre panels converge spectrally."""
    import scipy.stats

    points, weights = _panels(0.0, k, panel * std, order)

    def density(radius, mean_radius):
        noncentrality = (a * np.asarray(mean_radius) / std) ** 2
        return scipy.stats.ncx2.pdf((radius / std) ** 2, n, noncentrality) * 2 * radius / std**2

    kernel = density(points[None, :], points[:, None]) * weights[None, :]  # row r_i, column rho_j
    beyond = scipy.stats.ncx2.sf((k / std) ** 2, n, (a * points / std) ** 2)
    system = np.eye(points.size) - kernel
    length = np.linalg.solve(system, 1.0 + beyond)
    attempts = np.linalg.solve(system, beyond)
    distortion = np.linalg.solve(system, weight * points**2)
    restart = scipy.stats.chi2.pdf((points / std) ** 2, n) * 2 * points / std**2 * weights
    restart_beyond = scipy.stats.chi2.sf((k / std) ** 2, n)
    cycle = restart @ length + restart_beyond
    return float((restart @ attempts + restart_beyond) / cycle), float(restart @ distortion / cycle)
