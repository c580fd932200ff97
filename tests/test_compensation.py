"""(18) and the FCS (19)-(22): a worked example and the invariants as properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ger_abm.control import (
    clip_compensation,
    compensation_balance,
    edge_compensation_balance,
    fast_compensation,
)
from ger_abm.errors import ConfigError


def test_three_nodes_by_hand() -> None:
    # Triangle; GER 0 offers 40, GER 1 offers 20, GER 2 needs 30.
    a = np.ones((3, 3)) - np.eye(3)
    r = fast_compensation(a, [40.0, 20.0, -30.0])
    # (20): giver 0's needy neighbours: only 2 (need 30) -> b[2,0] = 40; b[2,1] = 20.
    np.testing.assert_allclose(r.offers, [[0, 0, 0], [0, 0, 0], [40, 20, 0]])
    # (21): 60 offered > 30 needed -> scale by 1/2.
    np.testing.assert_allclose(r.transfer, [[0, 0, 0], [0, 0, 0], [20, 10, 0]])
    np.testing.assert_allclose(r.mp_c, [20.0, 10.0, -30.0])
    np.testing.assert_allclose(r.unmatched, [20.0, 10.0, 0.0])


def test_path_split_in_proportion_to_need() -> None:
    a = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=float)
    r = fast_compensation(a, [-10.0, 60.0, -20.0])
    # Giver 1 offers 60 * 10/30 = 20 to GER 0 and 40 to GER 2; each accepts its need.
    np.testing.assert_allclose(r.offers[:, 1], [20.0, 0.0, 40.0])
    np.testing.assert_allclose(r.mp_c, [-10.0, 30.0, -20.0])


@st.composite
def graph_and_pc(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    s = draw(st.integers(1, 12))
    upper = draw(arrays(np.bool_, (s, s)))
    a = np.triu(upper, 1)
    a = (a | a.T).astype(float)
    p_c = draw(arrays(np.float64, (s,), elements=st.floats(-100, 100)))
    zero = draw(arrays(np.bool_, (s,)))
    return a, np.where(zero, 0.0, p_c)


@given(graph_and_pc())
@settings(max_examples=300, deadline=None)
def test_fcs_invariants(case: tuple[np.ndarray, np.ndarray]) -> None:
    a, p_c = case
    r = fast_compensation(a, p_c)
    t, mp = r.transfer, r.mp_c
    tol = 1e-9 * (1 + np.abs(p_c).sum())
    assert abs(mp.sum()) <= tol
    assert np.all(t >= 0)
    assert np.all(t[a == 0] == 0)  # only along edges (and never to itself)
    # Only from P_c > 0 to P_c < 0: transfer[i, j] > 0 needs p_c[j] > 0 and p_c[i] < 0.
    i, j = np.nonzero(t)
    assert np.all(p_c[j] > 0) and np.all(p_c[i] < 0)
    givers, takers = p_c > 0, p_c < 0
    assert np.all(mp[givers] >= -tol) and np.all(mp[givers] <= p_c[givers] + tol)
    assert np.all(mp[takers] <= tol) and np.all(mp[takers] >= p_c[takers] - tol)
    assert np.all(np.abs(mp[~givers & ~takers]) <= tol)


def test_clip_18() -> None:
    # P_B = 60 of P_BN = 80: at most 20 more discharge, at most 140 less.
    np.testing.assert_allclose(
        clip_compensation([50.0, -200.0, 10.0], 60.0, 80.0), [20.0, -140.0, 10.0]
    )
    np.testing.assert_allclose(clip_compensation([-50.0], -70.0, 80.0), [-10.0])
    np.testing.assert_allclose(
        clip_compensation([50.0, -50.0], 0.0, 80.0, limit_kw=30.0), [30.0, -30.0]
    )


@pytest.mark.parametrize(
    ("adjacency", "needle"),
    [
        ([[0, 1], [0, 0]], "adjacency[0,1] = 1.0 must equal adjacency[1,0]"),
        ([[1, 1], [1, 0]], "adjacency[0,0] = 1.0 must be 0"),
        ([[0, -1], [-1, 0]], "adjacency[0,1] = -1.0 must be >= 0"),
        ([[0, 1, 0], [1, 0, 1]], "adjacency.shape = (2, 3)"),
        ([[0, np.nan], [np.nan, 0]], "adjacency[0,1] = nan must be finite"),
    ],
)
def test_bad_adjacency(adjacency: list[list[float]], needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        fast_compensation(np.array(adjacency, dtype=float), np.zeros(len(adjacency)))
    assert needle in str(info.value)


def test_pc_shape_must_match() -> None:
    with pytest.raises(ConfigError, match=r"p_c.shape = \(3,\) must be \(2,\)"):
        fast_compensation(np.zeros((2, 2)), [1.0, 2.0, 3.0])


@given(st.integers(0, 10_000))
@settings(max_examples=50, deadline=None)
def test_per_edge_balance_equals_the_matrix_one(seed: int) -> None:
    """(22) from per-edge transfers (2, m) equals it from the (n, n) matrix (1e-12 kW: the
    same terms, summed in edge order instead of index order)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 25))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < 0.3]
    edges = np.array(pairs, dtype=int).reshape(-1, 2)
    t = np.where(rng.random((2, len(pairs))) < 0.5, rng.uniform(0, 50, (2, len(pairs))), 0.0)
    mat = np.zeros((n, n))
    mat[edges[:, 0], edges[:, 1]] = t[0]
    mat[edges[:, 1], edges[:, 0]] = t[1]
    got = edge_compensation_balance(edges, t, n)
    assert got.shape == (n,)
    np.testing.assert_allclose(got, compensation_balance(mat), rtol=0, atol=1e-12)
    assert abs(got.sum()) < 1e-9


_SPECIAL = [0.0, -0.0, 1e-310, -1e-310, 5e-324, 1e300, -1e300, float("inf"), -float("inf"),
            float("nan"), 1.0, -1.0, 0.1, 1 / 3]  # fmt: skip


def _vectors(seed: int, count: int) -> list[list[float]]:
    """Random vectors of 1..10 entries: wide magnitudes, signs, and special values."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        d = int(rng.integers(1, 11))
        v = rng.standard_normal(d) * 10.0 ** rng.integers(-12, 12, d)
        pick = rng.random(d) < 0.1
        v[pick] = rng.choice(np.array(_SPECIAL), int(pick.sum()))
        out.append([float(x) for x in v])
    return out


def _same(a: float, b: float) -> bool:
    return (a != a and b != b) or (a == b and np.signbit(a) == np.signbit(b))


def test_the_offers_list_form_is_the_array_one_bit_for_bit() -> None:
    """fcs_offers_list (the protocol's giver, on Python floats) gives fcs_offers_column's
    values over all-ones rows, every entry, sign of zero and NaN included."""
    from ger_abm.control.compensation import fcs_offers_column, fcs_offers_list

    rng = np.random.default_rng(1)
    for v in _vectors(2, 20_000):
        need = [max(-x, 0.0) for x in v]  # as the protocol forms them
        surplus = float(rng.choice([rng.random() * 100, 0.0, 1e-300, 1e300, 7.0]))
        with np.errstate(all="ignore"):  # (inf - inf and the like: NaN, as in the lists)
            want = fcs_offers_column(np.ones(len(need)), np.array(need), surplus).tolist()
            got = fcs_offers_list(need, surplus)
        assert len(got) == len(want) and all(map(_same, got, want)), (need, surplus)


def test_the_accept_list_form_is_the_array_one_bit_for_bit_where_it_counts() -> None:
    """fcs_accept_list (the protocol's receiver) gives fcs_accept_row's values wherever
    they are > 0 (what is agreed and sent), and is not > 0 wherever they are not."""
    from ger_abm.control.compensation import fcs_accept_list, fcs_accept_row

    rng = np.random.default_rng(3)
    heads = _vectors(4, 20_000)
    for v, h in zip(_vectors(5, 20_000), heads, strict=True):
        h = (h * len(v))[: len(v)]
        offers = [abs(x) if rng.random() < 0.9 else x for x in v]
        need = float(rng.choice([rng.random() * 100, 0.0, 1e-300, 1e300, 30.0, float("nan")]))
        with np.errstate(all="ignore"):
            want = fcs_accept_row(np.array(offers), need, np.array(h)).tolist()
            got = fcs_accept_list(offers, need, h)
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert (g > 0) == (w > 0), (offers, need, h)
            if w > 0:
                assert g == w, (offers, need, h)
