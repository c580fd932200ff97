"""(11)-(15) on constructed trajectories, both branches of SPEC-NOTES' reading."""

from __future__ import annotations

import numpy as np
import pytest

from ger_abm.control import buffer_shift

KW = dict(e_min=10.0, e_max=40.0, dt_h=0.25, eta_ch=0.9, eta_dis=0.9, tol_kwh=0.15)


def test_emin_branch() -> None:
    e_ref = np.array([30.0, 32.0, 25.0, 10.0, 15.0])
    j = np.array([[0, 0, 5, 10, 3], [0, 0, 1, 2, 0]], dtype=float)
    s = buffer_shift(e_ref, j, **KW)
    assert (s.t_a, s.t_b, s.branch) == (3, 1, "min")
    assert s.delta_e_res == pytest.approx(8.0)  # 40 - 32
    assert s.delta_e_sh == pytest.approx(0.25 * 18 / 0.9)  # = 5.0 < 8
    np.testing.assert_allclose(s.me_ref, [35.0, 37.0, 30.0, 15.0, 15.0])


def test_emin_branch_capped_by_residual() -> None:
    e_ref = np.array([30.0, 32.0, 25.0, 10.0, 15.0])
    j = np.array([[0, 0, 20, 25, 3], [0, 0, 0, 0, 0]], dtype=float)  # 0.25*45/0.9 = 12.5
    s = buffer_shift(e_ref, j, **KW)
    assert s.delta_e_sh == pytest.approx(8.0)
    np.testing.assert_allclose(s.me_ref[:4], e_ref[:4] + 8.0)
    assert s.me_ref[4] == 15.0


def test_emax_branch() -> None:
    e_ref = np.array([20.0, 15.0, 30.0, 39.9, 35.0])  # 39.9 is within 0.15 of E_max
    j = np.array([[0, 0, -4, -8, 0], [0, 0, 0, -2, 0]], dtype=float)
    s = buffer_shift(e_ref, j, **KW)
    assert (s.t_a, s.t_b, s.branch) == (3, 1, "max")
    assert s.delta_e_res == pytest.approx(-5.0)  # E_min - E_ref(t_b) = 10 - 15
    assert s.delta_e_sh == pytest.approx(0.9 * 0.25 * -14)  # -3.15 > -5
    np.testing.assert_allclose(s.me_ref, [16.85, 11.85, 26.85, 36.75, 35.0])


def test_emax_branch_capped_by_residual() -> None:
    e_ref = np.array([20.0, 12.0, 40.0])
    j = np.array([[-50.0, -50.0, -50.0]])
    s = buffer_shift(e_ref, j, **KW)
    assert (s.t_a, s.t_b) == (2, 1)
    assert s.delta_e_sh == pytest.approx(-2.0)  # dE_res = 10 - 12


def test_no_bound_reached() -> None:
    s = buffer_shift(np.array([20.0, 25.0, 30.0]), np.ones((1, 3)), **KW)
    assert (s.t_a, s.t_b, s.branch, s.delta_e_sh) == (None, None, None, 0.0)


def test_negative_violation_sum_does_not_shift_down_on_emin_branch() -> None:
    s = buffer_shift(np.array([12.0, 10.0]), -np.ones((1, 2)), **KW)
    assert s.t_a == 1 and s.delta_e_sh == 0.0


def test_first_bound_wins() -> None:
    s = buffer_shift(np.array([39.95, 10.0]), np.zeros((1, 2)), **KW)
    assert (s.t_a, s.branch) == (0, "max")
