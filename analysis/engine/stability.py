"""Linear stability of the engine's RK4 step about a state."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class StabilityReport:
    """Linear stability of RK4 about one state.

    What
    :meth:`~flexforce.analysis.engine.compiled.CompiledDiagram.rk4_stability`
    returns.

    Attributes
    ----------
    eigenvalues : ndarray
        Eigenvalues of the diagram's Jacobian, 1/s, fastest first.
    dt : float
        The step examined, s.
    amplification : float
        Largest ``|R(lambda dt)|`` over the eigenvalues with ``Re <= 0``,
        with ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``; <= 1 is stable.
    dt_limit : float
        Largest step for which every eigenvalue with ``Re <= 0`` lies in
        RK4's stability region, s.
    unstable : ndarray
        Eigenvalues with positive real part: the linearised diagram itself
        grows there, whatever the step.
    """

    eigenvalues: np.ndarray
    dt: float
    amplification: float
    dt_limit: float
    unstable: np.ndarray

    @property
    def stable(self):
        """True when the step is inside RK4's region for every stable mode."""
        return self.amplification <= 1.0


def rk4_factor(z):
    return np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)


def rk4_step_limit(eigenvalue):
    """Largest h with ``|R(eigenvalue h)| <= 1`` (eigenvalue with Re <= 0)."""
    size = abs(eigenvalue)
    if size == 0.0:
        return np.inf
    # RK4's region lies inside |z| < 2.8; bisect on the first exit.
    low, high = 0.0, 3.0 / size
    grid = np.linspace(0.0, high, 600)[1:]
    outside = np.flatnonzero(rk4_factor(eigenvalue * grid) > 1.0 + 1e-12)
    if outside.size == 0:
        return high
    high = grid[outside[0]]
    low = grid[outside[0] - 1] if outside[0] > 0 else 0.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        if rk4_factor(eigenvalue * middle) > 1.0 + 1e-12:
            high = middle
        else:
            low = middle
    return low
