"""Compensation: the clip (18) and the fast compensation strategy (FCS), (19)-(22).

Signs (SPEC-NOTES): ``NP_c``, ``P_c``, ``MP_c`` are positive when this GER sends energy to its
neighbours (its buffer discharges more), negative when it receives.

(20)-(21) read as a transfer matrix; (22) as printed sums rows of C with mixed signs, so
``MP_c(k) = sum_i transfer[i, k] - sum_j transfer[k, j]`` (sent minus received) is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ger_abm.control._checks import FloatArray, as_float_array
from ger_abm.errors import Problems


def clip_compensation(
    np_c: ArrayLike, p_b: ArrayLike, p_bn: ArrayLike, limit_kw: ArrayLike | None = None
) -> FloatArray:
    """(18): limit NP_c so that the buffer stays within its rating, ``|P_B + P_c| <= P_BN``.

    Both printed branches of (18) are the clip ``P_c = clip(NP_c, -P_BN - P_B, P_BN - P_B)``.

    Args:
        np_c: kW, the FLC's expected exchange power.
        p_b: kW, the buffer power the plan already asks for (> 0 discharging).
        p_bn: kW, buffer rating.
        limit_kw: kW, optional further limit ``|P_c| <= limit_kw`` (the R-port headroom;
            the paper: "the R-port rating P_RN limits it too").

    Returns:
        P_c, kW, broadcast shape.
    """
    np_c = np.asarray(np_c, dtype=float)
    p_b = np.asarray(p_b, dtype=float)
    p_bn = np.asarray(p_bn, dtype=float)
    lo = np.minimum(-p_bn - p_b, 0.0)
    hi = np.maximum(p_bn - p_b, 0.0)
    p_c = np.clip(np_c, lo, hi)
    if limit_kw is not None:
        lim = np.asarray(limit_kw, dtype=float)
        p_c = np.clip(p_c, -lim, lim)
    return np.asarray(p_c)


@dataclass(frozen=True, eq=False)
class FcsResult:
    """Outcome of one FCS round.

    Attributes:
        transfer: (s, s) kW, ``transfer[i, j] >= 0`` is the power sent from GER j to GER i.
        offers: (s, s) kW, the matrix B of (20): ``offers[i, j]`` offered by j to i.
        mp_c: (s,) kW, compensation actually carried out (22): sent minus received.
        unmatched: (s,) kW, ``P_c - MP_c``: what each GER wanted but did not get.
    """

    transfer: FloatArray
    offers: FloatArray
    mp_c: FloatArray
    unmatched: FloatArray


def check_adjacency(adjacency: ArrayLike, field: str = "adjacency") -> FloatArray:
    """Validate an adjacency matrix: square, finite, non-negative, symmetric, zero diagonal.

    Raises:
        ConfigError: naming the first bad entries.
    """
    p = Problems("adjacency")
    a = as_float_array(p, field, adjacency)
    p.raise_if_any()
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        p.add(f"{field}.shape", a.shape, "must be square (s, s)")
        p.raise_if_any()
    if np.any(a < 0):
        i, j = np.argwhere(a < 0)[0]
        p.add(f"{field}[{i},{j}]", float(a[i, j]), "must be >= 0")
    diag = np.flatnonzero(np.diag(a) != 0)
    if diag.size:
        p.add(
            f"{field}[{diag[0]},{diag[0]}]", float(a[diag[0], diag[0]]), "must be 0 (no self-loop)"
        )
    asym = np.argwhere(a != a.T)
    if asym.size:
        i, j = asym[0]
        p.add(
            f"{field}[{i},{j}]",
            float(a[i, j]),
            f"must equal {field}[{j},{i}] = {a[j, i]} (symmetric)",
        )
    p.raise_if_any()
    return a


def fcs_offers_column(a_row: FloatArray, need: FloatArray, surplus: float) -> FloatArray:
    """(20) for one giver j: its offers to the GERs it knows, (d,) kW.

    Args:
        a_row: (d,) row j of the adjacency over those GERs (j's neighbours, in ascending
            order: the giver's own view, degree-sized).
        need: (d,) their needs ``max(-P_c, 0)`` as j knows them (0 where unknown).
        surplus: j's own ``max(P_c, 0)``.

    :func:`fcs_offers` calls this for each column on the same neighbour-sized vectors, so
    the distributed protocol reproduces the centralised matrix exactly.
    """
    weighted = a_row * need  # a[j, i] need_i <= denom
    denom = float(weighted.sum())
    if denom > 0:
        # The ratio first (<= 1), so that tiny needs cannot overflow the division.
        return np.asarray(weighted / denom * surplus)
    return np.zeros_like(weighted)


def fcs_accept_row(
    offers_row: FloatArray, need: float, headroom_row: FloatArray | None = None
) -> FloatArray:
    """(21) for one receiver i: its accepted share of each offer, (d,) kW, over the givers
    whose offers it has (in ascending order: the receiver's own view, degree-sized).

    With ``headroom_row`` (kW, how much more each port may carry towards i before it reaches
    its rating P_RN), each acceptance is trimmed to it: the paper's master enforces its port
    limits, so ``|scheduled + compensation| <= P_RN`` holds on every edge.
    """
    total = offers_row.sum()
    if total > need and total > 0:
        accepted = np.asarray(offers_row * (need / total))
    else:
        accepted = np.asarray(offers_row * 1.0)
    if headroom_row is not None:
        accepted = np.minimum(accepted, np.maximum(headroom_row, 0.0))
    return accepted


#: Vectors shorter than this NumPy sums left to right from 0 (the base case of its pairwise
#: summation), as a Python loop does: below it the list forms (:func:`fcs_offers_list`,
#: :func:`fcs_accept_list`) are bit for bit the array ones (``tests/test_compensation.py``).
SEQUENTIAL_SUM = 8


def fcs_offers_list(need: list[float], surplus: float) -> list[float]:
    """:func:`fcs_offers_column` of a giver over all its neighbours (``a_row`` all ones),
    on Python floats: ``fcs_offers_column(np.ones(d), np.array(need), surplus).tolist()``
    bit for bit, without NumPy's per-call cost for a degree-sized vector (for
    ``d >= SEQUENTIAL_SUM`` it calls it)."""
    if len(need) >= SEQUENTIAL_SUM:
        out: list[float] = fcs_offers_column(np.ones(len(need)), np.array(need, dtype=float),
                                             surplus).tolist()  # fmt: skip
        return out
    w = [1.0 * float(x) for x in need]  # a[j, i] need_i, a = 1
    denom = 0.0
    for x in w:
        denom += x
    if denom > 0:
        return [x / denom * surplus for x in w]
    return [0.0] * len(w)


def fcs_accept_list(offers: list[float], need: float, headroom: list[float]) -> list[float]:
    """:func:`fcs_accept_row` on Python floats, with a headroom per offer:
    ``fcs_accept_row(np.array(offers), need, np.array(headroom)).tolist()`` bit for bit
    wherever that is > 0 (an entry that is not > 0, whose sign of zero NumPy's SIMD
    minimum may set otherwise, is 0.0 or NaN here); for ``d >= SEQUENTIAL_SUM`` it calls
    it."""
    if len(offers) >= SEQUENTIAL_SUM:
        out: list[float] = fcs_accept_row(np.array(offers, dtype=float), need,
                                          np.array(headroom, dtype=float)).tolist()  # fmt: skip
        return out
    row = [float(x) for x in offers]
    total = 0.0
    for x in row:
        total += x
    if total > need and total > 0:
        f = need / total
        acc = [x * f for x in row]
    else:
        acc = [x * 1.0 for x in row]
    res = []
    for a, h in zip(acc, headroom, strict=True):
        h = float(h)
        if a != a or h != h:  # np.minimum and np.maximum propagate NaN
            res.append(math.nan)
        else:
            lim = h if h > 0.0 else 0.0
            res.append(a if a <= lim else lim)
    return res


def fcs_offers(adjacency: FloatArray, p_c: FloatArray) -> FloatArray:
    """(20): ``b[i, j] = surplus_j a[j, i] need_i / sum_g a[j, g] need_g`` (0 if the sum is 0).

    Each giver j splits its surplus over its needy neighbours in proportion to their need.
    Column by column through :func:`fcs_offers_column` over j's neighbours, the giver's own
    computation.
    """
    need = np.maximum(-p_c, 0.0)
    surplus = np.maximum(p_c, 0.0)
    offers = np.zeros_like(adjacency)
    for j in np.flatnonzero(surplus > 0):
        nb = np.flatnonzero(adjacency[j])
        offers[nb, j] = fcs_offers_column(adjacency[j, nb], need[nb], float(surplus[j]))
    return offers


def fcs_accept(
    offers: FloatArray, p_c: FloatArray, headroom: FloatArray | None = None
) -> FloatArray:
    """(21): receiver i scales its offers down to its need when they exceed it, then trims
    each to its port's headroom ``headroom[i, j]`` (kW from j into i), if given.

    Row by row through :func:`fcs_accept_row` over the givers with an offer for i, the
    receiver's own computation.
    """
    need = np.maximum(-p_c, 0.0)
    out = np.zeros_like(offers)
    for i in range(offers.shape[0]):
        givers = np.flatnonzero(offers[i])
        if givers.size == 0:
            continue
        row = None if headroom is None else headroom[i, givers]
        out[i, givers] = fcs_accept_row(offers[i, givers], float(need[i]), row)
    return out


def compensation_balance(transfer: FloatArray) -> FloatArray:
    """(22) as corrected: ``MP_c(k) = sum_i transfer[i, k] - sum_j transfer[k, j]``, kW."""
    return np.asarray(transfer.sum(axis=0) - transfer.sum(axis=1))


def edge_compensation_balance(edges: np.ndarray, transfer_kw: FloatArray, n: int) -> FloatArray:
    """(22) from per-edge transfers, without an (n, n) matrix: ``MP_c`` (n,) kW.

    Args:
        edges: (m, 2) the GERs (a, b) of each edge.
        transfer_kw: (2, m) kW, row 0 the power sent from b into a (``transfer[a, b]``),
            row 1 from a into b (``transfer[b, a]``).
        n: how many GERs.

    Equals :func:`compensation_balance` of the matrix with those entries, each sum in edge
    order (the matrix sums in index order: up to the last bits the same).
    """
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    t = np.asarray(transfer_kw, dtype=float).reshape(2, -1)
    ends = edges.T.ravel()  # a_0 .. a_m-1, b_0 .. b_m-1
    sent = np.bincount(ends, weights=np.concatenate([t[1], t[0]]), minlength=n)
    received = np.bincount(ends, weights=t.ravel(), minlength=n)
    return np.asarray(sent - received, dtype=float)


def fast_compensation(
    adjacency: ArrayLike, p_c: ArrayLike, headroom: ArrayLike | None = None
) -> FcsResult:
    """The fast compensation strategy (19)-(22), centralised.

    Args:
        adjacency: (s, s) symmetric, zero diagonal, ``a[i, j] = 1`` where GERs i and j are
            connected.
        p_c: (s,) kW, each GER's clipped compensation (18), > 0 to send.
        headroom: (s, s) kW, optional: ``headroom[i, j]`` is how much more the port between
            j and i may carry from j into i before it reaches its rating; acceptances are
            trimmed to it.

    Returns:
        The transfers; invariants: ``sum MP_c = 0``; transfers only along edges, only from
        ``P_c > 0`` to ``P_c < 0``; ``0 <= MP_c <= P_c`` for givers and
        ``P_c <= MP_c <= 0`` for receivers.
    """
    a = check_adjacency(adjacency)
    p = Problems("fast_compensation")
    pc = as_float_array(p, "p_c", p_c, (a.shape[0],))
    head = None if headroom is None else as_float_array(p, "headroom", headroom, a.shape)
    p.raise_if_any()
    offers = fcs_offers(a, pc)
    transfer = fcs_accept(offers, pc, head)
    mp_c = compensation_balance(transfer)
    return FcsResult(transfer=transfer, offers=offers, mp_c=mp_c, unmatched=pc - mp_c)
