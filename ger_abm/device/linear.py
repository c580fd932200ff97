"""Exact discretisation of the linear averaged models, shared by one GER and the fleet.

Between events the inputs are constant, so ``x' = A x + B u`` steps exactly as
``x(t + h) = Phi(h) x(t) + Gamma(h) u`` with ``[[Phi, Gamma], [0, I]] = expm([[A, B], [0, 0]] h)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def discretise(a_aug: np.ndarray, n: int, h_ms: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` over ``h_ms`` for the augmented matrix ``a_aug`` of ``n`` states."""
    e = expm(a_aug * (h_ms / 1000.0))
    return e[:n, :n], e[:n, n:]


def window_powers(phi: np.ndarray, gam: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``Phi^j`` and ``sum_{i<j} Phi^i Gamma`` for j = 1..k, (k, n, n) and (k, n, m): every
    millisecond of a window from one state in one ``einsum``."""
    n, m = gam.shape
    pw = np.empty((k, n, n))
    acc = np.empty((k, n, m))
    p, g = np.eye(n), np.zeros((n, m))
    for j in range(k):
        g = phi @ g + gam
        p = phi @ p
        pw[j], acc[j] = p, g
    return pw, acc
