"""The batched device model: block integration against 1 ms stepping and against an ODE
solver; energy balance; steady state; bad parameters."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ger_abm.device.fleet import DeviceFleet, DeviceParams
from ger_abm.errors import ConfigError

G = 4


def _fleet(**kw: object) -> DeviceFleet:
    return DeviceFleet(DeviceParams(**kw), np.array([80.0, 60.0, 100.0, 40.0]),  # type: ignore[arg-type]
                       np.zeros(G), np.zeros(G), np.zeros(G))  # fmt: skip


def _inputs(
    seed: int, n: int, scale: float = 20.0
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(int(rng.integers(30, 900)), rng.normal(0, scale, G), rng.normal(0, scale / 2, G),
             rng.normal(0, scale, G)) for _ in range(n)]  # fmt: skip


def _stepped(f: DeviceFleet, segs: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> None:
    """The reference: every millisecond stepped, the saturation decided each step."""
    for h, pr, px, pu in segs:
        u = np.zeros((f.g, f.M))
        u[:, 0], u[:, 1], u[:, 2], u[:, 3] = f.w_ref, pr * 1e3, px * 1e3, pu * 1e3
        xs = f._stepped(h, u)
        f._book(xs)
        f.t_ms += h


@pytest.mark.parametrize("scale", [20.0, 70.0])  # 70 kW steps drive B-layers to their rating
def test_block_equals_millisecond_stepping(scale: float) -> None:
    segs = _inputs(3, 40, scale)
    a, b = _fleet(), _fleet()
    for s in segs:
        a.segment(*s)
    _stepped(b, segs)
    assert a.t_ms == b.t_ms
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-6)
    ea, eb = a.take_energy_j(), b.take_energy_j()
    for k in ea:
        np.testing.assert_allclose(ea[k], eb[k], rtol=1e-9, atol=1e-3)  # J
    np.testing.assert_allclose(a.u_min, b.u_min, rtol=1e-12)
    np.testing.assert_allclose(a.u_max, b.u_max, rtol=1e-12)
    if scale > 50:
        assert a.saturated_ms > 0  # the saturated branch was exercised


def test_matrices_against_an_ode_solver() -> None:
    """The exact discretisation against the ODE of the docstring, integrated by scipy."""
    f = _fleet()
    pr, px, pu = np.array([30.0, -10, 5, 2]), np.array([0.0, 8, -4, 1]), np.array([-12.0, 3, 9, -6])
    kp, ki, tb, tr = f.kp, f.ki, 1e-3, 5e-3

    def rhs_full(_t: float, y: np.ndarray) -> np.ndarray:
        w, z, pb, r, xx = y.reshape(5, G)
        ref = kp * (f.w_ref - w) + ki * z
        return np.concatenate([pb + r + xx + pu * 1e3, f.w_ref - w, (ref - pb) / tb,
                               (pr * 1e3 - r) / tr, (px * 1e3 - xx) / tr])  # fmt: skip

    y0 = np.concatenate([f.x[:, 0], f.x[:, 1], f.x[:, 2], f.x[:, 3], f.x[:, 4]])
    sol = solve_ivp(rhs_full, (0.0, 0.2), y0, method="LSODA", rtol=1e-10, atol=1e-8,
                    t_eval=[0.2])  # fmt: skip
    f.segment(200, pr, px, pu)
    want = sol.y[:, -1].reshape(5, G)
    np.testing.assert_allclose(f.x[:, 0], want[0], rtol=1e-7)
    np.testing.assert_allclose(f.x[:, 2], want[2], rtol=1e-6, atol=1e-2)
    np.testing.assert_allclose(f.x[:, 3], want[3], rtol=1e-7, atol=1e-3)


def test_energy_balance_and_steady_state() -> None:
    f = _fleet()
    w0 = f.bus_energy_j()
    for s in _inputs(5, 60):
        f.segment(*s)
    e = f.take_energy_j()
    # Every joule into the bus is in its capacitor: B-layer + ports + U-layer = dW.
    np.testing.assert_allclose(e["pos"] + e["neg"] + e["r"] + e["x"] + e["u"],
                               f.bus_energy_j() - w0, atol=1e-5)  # fmt: skip
    assert np.all(e["pos"] >= 0) and np.all(e["neg"] <= 0)
    # A steady state stays put: the B-layer takes the balance, the bus at 600 V.
    g = _fleet()
    pr, px, pu = np.full(G, 10.0), np.full(G, -4.0), np.full(G, 20.0)
    g.set_steady(pr, px, pu)
    g.take_u_extremes()
    g.segment(5_000, pr, px, pu)
    np.testing.assert_allclose(g.u_bus(), 600.0, rtol=1e-12)
    np.testing.assert_allclose(g.p_b_kw(), -(pr + px + pu), rtol=1e-10)
    lo, hi = g.take_u_extremes()
    assert np.all(hi - lo < 1e-9)


def test_capture_keeps_every_millisecond() -> None:
    f = _fleet(capture_ms=((500, 1_700),))
    for s in [(1_000, np.full(G, 5.0), np.zeros(G), np.zeros(G)),
              (1_000, np.full(G, -30.0), np.zeros(G), np.full(G, 10.0))]:  # fmt: skip
        f.segment(*s)
    t, u, p_b = f.trace.arrays()
    np.testing.assert_array_equal(t, np.arange(501, 1_701))
    assert u.shape == p_b.shape == (1_200, G)
    # The step at 1000 ms shows as a transient of the bus in the trace.
    assert np.abs(u[t > 1_000] - 600).max() > 0.5
    assert np.abs(u[t <= 1_000] - 600).max() < np.abs(u[t > 1_000] - 600).max()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("j_per_kw", 0.0),
        ("tau_r_ms", -1.0),
        ("u_bus_v", float("nan")),
        ("window_ms", 3),
        ("bandwidth_rad_s", 900.0),
    ],
)
def test_bad_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        DeviceParams(**{field: value}).validate()  # type: ignore[arg-type]


def test_bad_capture_and_ratings() -> None:
    with pytest.raises(ConfigError, match=r"capture_ms\[0\]"):
        DeviceParams(capture_ms=((5, 2),)).validate()
    with pytest.raises(ConfigError, match="p_bn_kw"):
        DeviceFleet(DeviceParams(), np.array([80.0, -1.0]), np.zeros(2), np.zeros(2), np.zeros(2))


def test_discharge_part_by_sign() -> None:
    """One definition for the single GER and the fleet: a step that starts or ends at zero
    has one sign; a crossing splits the exact total by the triangles' areas."""
    from ger_abm.device.linear import discharge_part

    p0 = np.array([0.0, 0.0, 5.0, -5.0, 3.0, -1.0, 2.0])
    p1 = np.array([-4.0, 4.0, 0.0, 0.0, 1.0, -2.0, -2.0])
    dq = np.array([-2.0, 2.0, 2.5, -2.5, 2.0, -1.5, 0.0])
    pos = discharge_part(p0, p1, dq)
    np.testing.assert_allclose(pos, [0.0, 2.0, 2.5, 0.0, 2.0, 0.0, 0.0])
    # A crossing from +3 to -1 with dq = 1: triangles 9:1, total 1 -> discharge 9/8.
    np.testing.assert_allclose(discharge_part(3.0, -1.0, 1.0), 9 / 8)
