"""What a solver backend returns, and the protocol both backends implement."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class SolveResult:
    ok: bool
    status: int  # backend status code (0 = success)
    message: str
    x: np.ndarray  # (N+1, 8) predicted states
    u: np.ndarray  # (N, 3) inputs
    iterations: int
    time_s: float


class SolverBackend(Protocol):
    name: str

    def solve(self, x0: np.ndarray, params: np.ndarray) -> SolveResult:
        """One control step from state x0 with per-node parameters (N+1, n_p)."""
        ...

    def reset(self) -> None:
        """Forget the warm start (next solve starts from a cold guess)."""
        ...

    def set_guess(self, xs: np.ndarray, us: np.ndarray) -> None:
        """Replace the warm start by a given trajectory."""
        ...
