"""Exact discretisation of the linear averaged models, shared by one GER and the fleet.

Between events the inputs are constant, so ``x' = A x + B u`` steps exactly as
``x(t + h) = Phi(h) x(t) + Gamma(h) u`` with ``[[Phi, Gamma], [0, I]] = expm([[A, B], [0, 0]] h)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from ger_abm.errors import Problems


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


def discharge_part(p0: np.ndarray, p1: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The part of each step's B-layer energy ``dq`` (J, exact) delivered while discharging.

    ``p0`` and ``p1`` are the power at the step's ends.  Without a sign change the split is
    exact (a step that starts or ends at zero has one sign).  With one (rare: a single step
    around a reversal), the zero crossing is placed by linear interpolation of the end
    powers and the two triangles, whose areas go as p^2, are scaled to the exact total.
    The charging part is ``dq - discharge_part(...)``.
    """
    p0, p1, dq = np.asarray(p0, float), np.asarray(p1, float), np.asarray(dq, float)
    same = ((p0 >= 0) & (p1 >= 0)) | ((p0 <= 0) & (p1 <= 0))
    a0, a1 = p0 * p0, p1 * p1
    differ = a0 != a1
    part0 = np.where(differ, dq * a0 / np.where(differ, a0 - a1, 1.0), 0.5 * dq)
    crossing = np.where(p0 > 0, part0, dq - part0)
    return np.asarray(np.where(same, np.where(p0 + p1 > 0, dq, 0.0), crossing))


def check_loop_speed(p: Problems, field: str, bandwidth_rad_s: float, tau_b_ms: float) -> None:
    """The bus loop must be slower than the B-layer's inner loop: bandwidth * tau_b < 0.5."""
    if bandwidth_rad_s * tau_b_ms / 1000 > 0.5:
        p.add(field, bandwidth_rad_s,
              f"is too fast for tau_b_ms = {tau_b_ms} (needs bandwidth * tau_b < 0.5)")  # fmt: skip
