"""Independent references for the solver's claims, written from docs/model.md alone.

Nothing here imports the code under test except ``refined_J``, which re-solves on a
finer or larger grid (the refinement check of docs/model.md section 4).
"""
import math

import numpy as np
import scipy.stats


def simulate(model, theta, send_rule, *, trials, horizon, seed, delay="one-step", burn_in=0):
    """Plain time-domain Monte Carlo of e[k+1] = (1 - delta) A e + xi from e = 0.

    Returns the per-trial average costs, shape (trials,).
    """
    rng = np.random.default_rng(seed)
    A = model.plant.A
    weight = model.M if delay == "one-step" else model.Sigma
    eigenvalues, vectors = np.linalg.eigh(model.Xi)
    noise = vectors * np.sqrt(np.clip(eigenvalues, 0, None))  # Xi may be singular
    e = np.zeros((trials, model.n))
    totals = np.zeros(trials)
    for step in range(horizon + burn_in):
        send = send_rule(e)
        cost = np.where(send, theta, np.einsum("ti,ij,tj->t", e, weight, e))
        if step >= burn_in:
            totals += cost
        e = np.where(send[:, None], 0.0, e @ A.T) + rng.standard_normal(e.shape) @ noise.T
    return totals / horizon


def dense_scalar_reference(a, weight, std, theta, cells=2001, reach=12.0):
    """J* and VoI of e[k+1] = (1 - delta) a e + xi, xi ~ N(0, std^2), stage cost weight e^2.

    A dense, nearest-cell MDP on ``cells`` cells of |e| <= reach * std, written from
    docs/model.md section 3 alone; mass that leaves the cells sends.

    Returns
    -------
    J : float
    voi : callable
        VoI(e) = weight e^2 + E h(a e + xi) - theta - J, E by the same cell masses.
    """
    edges = np.linspace(-reach * std, reach * std, cells + 1)
    centers = (edges[1:] + edges[:-1]) / 2

    def masses(means):
        return np.diff(scipy.stats.norm.cdf((edges[None, :] - np.asarray(means)[:, None]) / std), axis=1)

    wait = masses(a * centers)
    restart = masses([0.0])[0]
    h = np.zeros(centers.size)
    h_out = 0.0
    for _ in range(20000):
        send_value = theta + restart @ h + (1 - restart.sum()) * h_out
        wait_value = weight * centers**2 + wait @ h + (1 - wait.sum(axis=1)) * h_out
        Th = np.minimum(send_value, wait_value)
        span = np.ptp(np.append(Th - h, send_value - h_out))
        h, h_out = Th - Th[centers.size // 2], send_value - Th[centers.size // 2]
        if span < 1e-12:
            break
    J = float(restart @ h + (1 - restart.sum()) * h_out)  # = E h(xi), as h(0) = 0

    def voi(e):
        e = np.atleast_1d(np.asarray(e, dtype=float))
        row = masses(a * e)
        return weight * e**2 + row @ h + (1 - row.sum(axis=1)) * h_out - theta - J

    return J, voi


def refined_J(model, theta, solution, *, spacing=(1.0,), box=1.0, delay="one-step", max_memory=2**33,
              loss=0.0):
    """J* re-solved on the automatic solution's box grown by ``box``, with its spacing
    multiplied by ``spacing`` (one factor, or one per axis of z), on a link of ``loss``."""
    from workers.value_iteration import _Coordinates, _odd_points, _Truncation

    factors = np.broadcast_to(np.asarray(spacing, dtype=float), (len(solution.box),))
    widths = np.asarray(solution.box) * box
    shape = tuple(_odd_points(w, s * f) for w, s, f in zip(widths, solution.spacing, factors))
    truncation = _Truncation(_Coordinates(model, delay, loss), theta, widths, shape, solution.tol,
                             solution.max_iter, max_memory)
    return truncation.J


def simulated_cost(model, theta, policy, *, trials, horizon, seed, burn_in=50, delay="one-step"):
    """(mean, standard error) of the per-trial average cost of ``policy``, after a burn-in."""
    costs = simulate(model, theta, policy, trials=trials, horizon=horizon, seed=seed, burn_in=burn_in,
                     delay=delay)
    return float(costs.mean()), float(costs.std(ddof=1) / math.sqrt(costs.size))


def isotropic_plant(n, a, rotation=None, *, noise=1.0):
    """The isotropic plant of docs/model.md section 10: A = a U (U orthogonal, the identity by
    default), B = C = Q = R = I, W = V = ``noise`` I. Its M and Xi are multiples of I."""
    from workers.model import Plant

    U = np.eye(n) if rotation is None else np.asarray(rotation, dtype=float)
    identity = np.eye(n)
    return Plant(A=a * U, B=identity, C=identity, W=noise * identity, V=noise * identity, Q=identity,
                 R=identity)


def radial_J(n, a, weight, std, theta, *, cells=400, reach=None, tol=1e-12):
    """J* of the isotropic problem (docs/model.md section 10) as a 1-D problem in r = |e|.

    The stage cost is ``weight`` r^2, xi ~ N(0, std^2 I_n), and |a r u + xi|^2 / std^2
    is noncentral chi-square with n degrees of freedom and noncentrality (a r / std)^2
    whatever the unit vector u (so rotations of A do not change it). A dense MDP on
    cells of r in [0, reach] with cell masses from that distribution (mass beyond
    ``reach`` sends). A cell edge sits on the send boundary r* (moved there until it settles),
    so h is smooth inside every cell and the rounding errs as width^2: solved at
    ``cells`` and twice as many, and extrapolated (Richardson).

    Returns
    -------
    float
    """
    if reach is None:  # past the send boundary (weight r^2 > theta) and the noise, with room
        reach = 1.5 * math.sqrt(theta / weight) + 10 * std
    _, kink = _radial_dense(n, a, weight, std, theta, (cells, 0), reach, tol, None)
    # the same split of cells inside and beyond r* at both levels, so that the width^2
    # error shrinks by 4 everywhere
    inside = None if kink is None else max(2, round(cells * kink / reach))
    gains = []
    for factor in (1, 2):
        split = (factor * cells, 0 if inside is None else factor * inside)
        for _ in range(6):  # the boundary moves with the cells: put the edge where it settles
            gain, moved = _radial_dense(n, a, weight, std, theta, split, reach, tol, kink)
            settled = moved is None or abs(moved - kink) < 1e-4 * reach / split[0]
            kink = moved
            if settled:
                break
        gains.append(gain)
    return (4 * gains[1] - gains[0]) / 3


def _radial_dense(n, a, weight, std, theta, split, reach, tol, kink):
    """(gain, send boundary) of the radial MDP on ``split`` = (cells, of them inside
    ``kink``) cells; evenly spaced without a kink."""
    cells, inner = split
    if kink is None or not inner:
        edges = np.linspace(0.0, reach, cells + 1)
    else:
        edges = np.concatenate([np.linspace(0.0, kink, inner + 1), np.linspace(kink, reach, cells - inner + 1)[1:]])
    centers = (edges[1:] + edges[:-1]) / 2

    def masses(radii):
        noncentrality = (a * np.asarray(radii)[:, None] / std) ** 2
        return np.diff(scipy.stats.ncx2.cdf((edges[None, :] / std) ** 2, n, noncentrality), axis=1)

    wait = masses(centers)
    restart = np.diff(scipy.stats.chi2.cdf((edges / std) ** 2, n))
    quad = weight * centers**2
    h = np.zeros(cells)
    h_out = 0.0
    stay = wait.sum(axis=1)
    for _ in range(200_000):
        send_value = theta + restart @ h + (1 - restart.sum()) * h_out
        wait_value = quad + wait @ h + (1 - stay) * h_out
        Th = np.minimum(send_value, wait_value)
        span = np.ptp(np.append(Th - h, send_value - h_out))
        gain = (max((Th - h).max(), send_value - h_out) + min((Th - h).min(), send_value - h_out)) / 2
        h, h_out = Th - Th[0], send_value - Th[0]
        if span < tol:
            break
    voi = wait_value - send_value
    crossing = np.flatnonzero((voi[:-1] < 0) & (voi[1:] >= 0))
    if not crossing.size:
        return float(gain), None
    i = crossing[0]
    return float(gain), float(centers[i] + (centers[i + 1] - centers[i]) * voi[i] / (voi[i] - voi[i + 1]))


def batch_reactor_plant(C=None, *, h=0.05, noise=0.01):
    """The batch reactor of Walsh and Ye, held for ``h`` (zero-order hold), with
    W = V = ``noise`` I, Q = I, R = I and C = I unless given."""
    import scipy.linalg

    from workers.model import Plant

    A = np.array([[1.38, -0.2077, 6.715, -5.676], [-0.5814, -4.29, 0, 0.675],
                  [1.067, 4.273, -6.654, 5.893], [0.048, 4.273, 1.343, -2.104]])
    B = np.array([[0, 0], [5.679, 0], [1.136, -3.146], [1.136, 0]])
    augmented = np.zeros((6, 6))
    augmented[:4, :4], augmented[:4, 4:] = A, B
    held = scipy.linalg.expm(augmented * h)
    C = np.eye(4) if C is None else np.asarray(C, dtype=float)
    return Plant(A=held[:4, :4], B=held[:4, 4:], C=C, W=noise * np.eye(4), V=noise * np.eye(len(C)),
                 Q=np.eye(4), R=np.eye(2))
