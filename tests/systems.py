"""Plants the tests share: the paper's example and harder cases around it."""
import numpy as np

from workers.model import Plant, derive


def paper_plant() -> Plant:
    """docs/model.md section 7."""
    return Plant(
        A=[[1.3, 0], [0, -1.1]], B=[[0.1], [0.1]], C=np.eye(2),
        W=0.001 * np.eye(2), V=0.001 * np.eye(2), Q=np.eye(2), R=1,
    )


def scalar_plant() -> Plant:
    return Plant(A=1.2, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0)


def coupled_plant() -> Plant:
    """Non-diagonal A with complex eigenvalues (|lambda| ~ 1.05) and correlated noise."""
    return Plant(
        A=[[1.0, 0.35], [-0.3, 1.0]], B=[[0.1], [0.05]], C=[[1.0, 0.2], [0.0, 1.0]],
        W=[[0.002, 0.0008], [0.0008, 0.001]], V=[[0.001, 0.0002], [0.0002, 0.002]],
        Q=[[1.0, 0.2], [0.2, 0.5]], R=0.5,
    )


def three_state_plant() -> Plant:
    return Plant(
        A=[[1.1, 0.3, 0.0], [-0.3, 0.95, 0.2], [0.0, 0.1, 0.9]],
        B=[[0.1, 0.0], [0.0, 0.1], [0.1, 0.1]], C=np.eye(3),
        W=0.01 * np.eye(3), V=0.01 * np.eye(3), Q=np.eye(3), R=np.eye(2),
    )


PLANTS = {
    "scalar": scalar_plant,
    "paper": paper_plant,
    "coupled": coupled_plant,
    "three_state": three_state_plant,
}


def model_of(name: str):
    return derive(PLANTS[name]())


def one_output_plant() -> Plant:
    """The paper's plant seen through one output, y = x_0 + x_1: Xi has rank 1, but A
    carries the noise into both directions (the reachable subspace is the plane)."""
    return Plant(
        A=[[1.3, 0], [0, -1.1]], B=[[0.1], [0.1]], C=[[1.0, 1.0]],
        W=0.001 * np.eye(2), V=0.001, Q=np.eye(2), R=1,
    )


def unobserved_stable_mode_plant() -> Plant:
    """A stable mode that no output sees: Xi has rank 1 and e only ever moves along x_0."""
    return Plant(
        A=[[1.3, 0], [0, 0.5]], B=[[0.1], [0.1]], C=[[1.0, 0.0]],
        W=0.001 * np.eye(2), V=0.001, Q=np.eye(2), R=1,
    )


def rotation(n: int, angle: float) -> np.ndarray:
    """U, shape (n, n): the plane rotation of the first two axes by ``angle``."""
    U = np.eye(n)
    U[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    return U


def rotated(plant: Plant, angle: float) -> Plant:
    """``plant`` in state coordinates x' = U x (``rotation``): the same loop, so the same
    J*, the same law (VoI'(U e) = VoI(e)) and the same eta; only the entries differ."""
    U = rotation(plant.n, angle)
    return Plant(A=U @ plant.A @ U.T, B=U @ plant.B, C=plant.C @ U.T, W=U @ plant.W @ U.T, V=plant.V,
                 Q=U @ plant.Q @ U.T, R=plant.R)


SINGULAR_PLANTS = {
    "one_output": one_output_plant,
    "unobserved_stable_mode": unobserved_stable_mode_plant,
}
