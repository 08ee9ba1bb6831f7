"""Geometric baseline of paper 000, section V.A.

Once a cube corner touches the platform the cube rotates about that corner until it lies flat.
q is the distance from the platform edge to the cube centre, the regrasp succeeds iff
|d - q| <= g, and the final pose follows from the action.  gamma folds alpha into the cube's
symmetry range: the paper gives alpha on [0, pi/4] -> alpha, [pi/4, pi/2] -> alpha - pi/2; we
extend it periodically (period pi/2) to other alpha.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import as_matrix


class GeometricModel:
    """c_mm: hand centre to platform edge when placing; w_mm: cube side; g_mm: grasp tolerance."""

    def __init__(self, *, c_mm: float, w_mm: float = 50.0, g_mm: float) -> None:
        self.c_mm = c_mm
        self.w_mm = w_mm
        self.g_mm = g_mm

    def _check(self) -> None:
        for name in ("c_mm", "w_mm", "g_mm"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if self.w_mm <= 0 or self.g_mm < 0:
            raise ValueError(f"w_mm, g_mm: expected w_mm > 0 and g_mm >= 0, got "
                             f"{self.w_mm}, {self.g_mm}")

    def q(self, s: object) -> np.ndarray:
        """Distance platform edge -> cube centre after settling, per state s = (x, y, theta)."""
        self._check()
        S = as_matrix("s", s, 3)
        y, th = S[:, 1], S[:, 2]
        half = self.w_mm / 2.0
        pos = self.c_mm + y + half * (np.sin(th) - np.cos(th) + 1.0)
        neg = self.c_mm + y + half * (np.sin(th) + np.cos(th) - 1.0)
        return np.where(th >= 0.0, pos, neg)

    def _q_and_actions(self, q_mm: object, a: object) -> tuple[np.ndarray, np.ndarray]:
        """Checked q (one per action row, or one for all) and actions."""
        self._check()
        A = as_matrix("a", a, 3)
        q = as_matrix("q_mm", np.asarray(q_mm, dtype=np.float64).reshape(-1, 1), 1)[:, 0]
        if q.shape[0] == 1 and A.shape[0] > 1:
            q = np.repeat(q, A.shape[0])
        if q.shape[0] != A.shape[0]:
            raise ValueError(f"q_mm: expected {A.shape[0]} values like a, got {q.shape[0]}")
        return q, A

    def grasped_from_q(self, q_mm: object, a: object) -> np.ndarray:
        """|d - q| <= g for given q (also the platform condition, q measured on the platform)."""
        q, A = self._q_and_actions(q_mm, a)
        return np.abs(A[:, 0] - q) <= self.g_mm

    def s_next_from_q(self, q_mm: object, a: object) -> np.ndarray:
        """Final pose s' = ((q-d) cos a + (z - w/2) sin a, (q-d) sin a - (z - w/2) cos a, gamma)."""
        q, A = self._q_and_actions(q_mm, a)
        d, z, al = A[:, 0], A[:, 1], A[:, 2]
        u, v = q - d, z - self.w_mm / 2.0
        gamma = np.mod(al + math.pi / 4.0, math.pi / 2.0) - math.pi / 4.0
        # the paper's boundary alpha = pi/4 belongs to the first branch
        gamma = np.where(np.isclose(al, math.pi / 4.0), math.pi / 4.0, gamma)
        return np.column_stack([u * np.cos(al) + v * np.sin(al),
                                u * np.sin(al) - v * np.cos(al), gamma])

    def predict_grasped(self, s: object, a: object) -> np.ndarray:
        """In-hand condition: grasped iff |d - q(s)| <= g."""
        return self.grasped_from_q(self.q(s), a)

    def predict_proba(self, s: object, a: object) -> np.ndarray:
        """0/1 probabilities (the geometric model is deterministic)."""
        return self.predict_grasped(s, a).astype(np.float64)

    def predict_s_next(self, s: object, a: object) -> np.ndarray:
        """In-hand condition: final pose from q(s) and a."""
        return self.s_next_from_q(self.q(s), a)
