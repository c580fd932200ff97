"""The buffer-reference shift (11)-(14) and the uncomfortable index (15).

SPEC-NOTES fixes the reading: indices are 0-based here (reports add 1); ``t_a`` is the first
interval whose ``E_ref`` comes within ``tol_kwh`` of a bound; the E_max branch of (13) is
printed with a typo and uses ``argmin`` and ``E_min - E_ref(t_b)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ger_abm.control._checks import FloatArray


@dataclass(frozen=True, eq=False)
class ShiftResult:
    """Outcome of (11)-(14).

    Attributes:
        t_a: 0-based interval where E_ref first reaches E_min or E_max (14), or None.
        t_b: 0-based peak (E_min branch) or trough (E_max branch) in [0, t_a] (13), or None.
        branch: ``"min"``, ``"max"`` or None.
        delta_e_res: kWh, the room at t_b (13): ``E_max - E_ref(t_b)`` (>= 0) or
            ``E_min - E_ref(t_b)`` (<= 0); 0 without t_a.
        delta_e_sh: kWh, the shift (12): >= 0 on the E_min branch, <= 0 on the E_max branch.
        me_ref: (T,) kWh, ``E_ref + delta_e_sh`` on ``[0, t_a]``, else ``E_ref`` (11).
    """

    t_a: int | None
    t_b: int | None
    branch: str | None
    delta_e_res: float
    delta_e_sh: float
    me_ref: FloatArray


def buffer_shift(
    e_ref: ArrayLike,
    j: ArrayLike,
    *,
    e_min: float,
    e_max: float,
    dt_h: float,
    eta_ch: float,
    eta_dis: float,
    tol_kwh: float,
) -> ShiftResult:
    """Shift the buffer's energy reference where it reaches a bound, (11)-(14).

    Args:
        e_ref: (T,) kWh, planned energy at the end of each interval.
        j: (Ns, T) kW, band violations (3) of the same plan.
        e_min, e_max: kWh, the energy bounds.
        dt_h: h, interval length.
        eta_ch, eta_dis: efficiencies.
        tol_kwh: how close to a bound counts as reaching it (14).

    Returns:
        The shift.  On the E_min branch, (12) reads
        ``min(dt * sum_{k<=t_a} sum_i J_i(k) / eta_dis, dE_res)``, floored at 0 (a negative
        sum would move the reference away from the energy it lacks); on the E_max branch
        ``max(eta_ch * dt * sum J, dE_res)``, capped at 0.
    """
    e_ref = np.asarray(e_ref, dtype=float)
    j = np.asarray(j, dtype=float)
    # No interval reaches a bound: its lowest and highest energies tell (fmin / fmax pass
    # over NaN, which reaches nothing), without the comparisons' arrays.
    if e_ref.ndim == 1 and e_ref.size and not (
        float(np.fmin.reduce(e_ref)) <= e_min + tol_kwh
        or float(np.fmax.reduce(e_ref)) >= e_max - tol_kwh
    ):
        return ShiftResult(None, None, None, 0.0, 0.0, e_ref.copy())
    at_min = e_ref <= e_min + tol_kwh
    at_max = e_ref >= e_max - tol_kwh
    hit = at_min | at_max
    if not hit.any():
        return ShiftResult(None, None, None, 0.0, 0.0, e_ref.copy())
    t_a = int(hit.argmax())  # the first
    window = e_ref[: t_a + 1]
    j_sum = float(j[:, : t_a + 1].sum())
    if at_min[t_a]:
        branch = "min"
        t_b = int(np.argmax(window))
        delta_e_res = e_max - float(e_ref[t_b])
        delta_e_sh = max(0.0, min(dt_h * j_sum / eta_dis, delta_e_res))
    else:
        branch = "max"
        t_b = int(np.argmin(window))
        delta_e_res = e_min - float(e_ref[t_b])
        delta_e_sh = min(0.0, max(eta_ch * dt_h * j_sum, delta_e_res))
    me_ref = e_ref.copy()
    me_ref[: t_a + 1] += delta_e_sh
    return ShiftResult(t_a, t_b, branch, delta_e_res, delta_e_sh, me_ref)


def uncomfortable_index(j: ArrayLike, p_ref: ArrayLike, p_rn: ArrayLike,
                        base: FloatArray | None = None) -> FloatArray:  # fmt: skip
    """UC of (15): ``sum_k (J_i(k) / P_Ri^ref(k))^2``; where ``P_ref = 0``, divide by ``P_RN``.

    Args:
        j: (Ns, T) kW.
        p_ref: (Ns, T) kW.
        p_rn: (Ns,) kW.
        base: the divisor of ``p_ref`` and ``p_rn``, where the caller has it already
            (:meth:`~ger_abm.control.problem.MmpcProblem.terms`).

    Returns:
        (Ns,) dimensionless.
    """
    j = np.asarray(j, dtype=float)
    if base is None:
        base = uc_divisor(p_ref, p_rn)
    return np.asarray(np.add.reduce((j / base) ** 2, axis=-1))  # (leading axes: batches)


def uc_divisor(p_ref: ArrayLike, p_rn: ArrayLike) -> FloatArray:
    """The divisor of (15) per port and interval: ``|P_ref|``, or ``P_RN`` where ``P_ref =
    0``; (Ns, T) kW."""
    p_ref = np.asarray(p_ref, dtype=float)
    return np.where(p_ref != 0.0, np.abs(p_ref), np.asarray(p_rn, dtype=float)[:, None])
