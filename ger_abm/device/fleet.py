"""The device model for a whole network, batched: every GER's DC bus, B-layer and R-ports.

In a network run a GER's R-port converters share one time constant, so their sum into the
bus is itself a first-order response of the summed setpoints (superposition): one
equivalent converter for the ports to other GERs and one for the grid port are exact for
the bus.  Every GER then has the same linear structure (the equations of
:mod:`ger_abm.device.model`), with the state::

    0 W    bus energy C u_bus^2 / 2, J          5 q_b  integral of p_b, J
    1 z    PI integral of W_ref - W, J s        6 q_r  integral of p_r, J
    2 p_b  B-layer power into the bus, W        7 q_x  integral of p_x, J
    3 p_r  ports to other GERs, into the bus, W 8 q_u  integral of p_u, J
    4 p_x  grid port, into the bus, W

and the inputs ``[W_ref, p_r_set, p_x_set, p_u, p_b_sat]``.  The whole fleet advances with
one matrix product per step.

After every change of input the fleet is evaluated at every millisecond for ``window_ms``
(the transient, with the PI checked against P_BN each millisecond), then jumps exactly to
the next change.  A window in which any GER's PI exceeds P_BN is stepped millisecond by
millisecond in the saturated mode for that GER (integrator frozen, p_b driven to +-P_BN),
and the next window is checked again.  ``capture`` windows keep every millisecond.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from ger_abm.device.linear import check_loop_speed, discharge_part, discretise, window_powers
from ger_abm.errors import ConfigError, Problems

J_PER_KWH = 3.6e6
#: The largest value of each device parameter (the least is > 0).
DEVICE_MAX = {"u_bus_v": 1e5, "j_per_kw": 1e6, "tau_r_ms": 1e4, "tau_b_ms": 1e4,
              "bandwidth_rad_s": 1e6, "trip_band_pct": 100.0}  # fmt: skip
MAX_WINDOW_MS = 10_000
#: The capture windows keep every millisecond: at most an hour in all.
MAX_CAPTURE_MS = 3_600_000


@dataclass(frozen=True)
class DeviceParams:
    """Device parameters shared by a network's GERs.

    Attributes:
        u_bus_v: rated bus voltage, V.
        j_per_kw: DC-link stored energy per kW of B-layer rating at ``u_bus_v`` (SPEC-NOTES:
            about 10 J/kW), J/kW.
        tau_r_ms: R-layer converters' first-order time constant, ms.
        tau_b_ms: B-layer inner power loop, ms.
        bandwidth_rad_s: bus-voltage loop (PI on the stored energy, Kp = 2w, Ki = w^2), rad/s.
        window_ms: milliseconds evaluated after each change of input.
        capture_ms: ``(start, end)`` windows, ms, in which every millisecond is kept.
        trip_band_pct: the buses' protection band, % of ``u_bus_v``: a bus outside it is
            a ``trip`` event (:mod:`ger_abm.engine.invariants`).
    """

    u_bus_v: float = 600.0
    j_per_kw: float = 10.0
    tau_r_ms: float = 5.0
    tau_b_ms: float = 1.0
    bandwidth_rad_s: float = 300.0
    window_ms: int = 150
    capture_ms: tuple[tuple[int, int], ...] = field(default=())
    trip_band_pct: float = 10.0

    def validate(self, where: str = "device", problems: Problems | None = None) -> None:
        """Raise :class:`ConfigError` naming every bad field (or, given ``problems``, record
        them there)."""
        p = Problems("DeviceParams") if problems is None else problems
        ok = True
        for f, hi in DEVICE_MAX.items():
            v = getattr(self, f)
            number = isinstance(v, int | float) and not isinstance(v, bool)
            if not (number and math.isfinite(v) and 0 < v <= hi):
                p.add(f"{where}.{f}", v, f"must be a finite number in (0, {hi:g}]")
                ok = False
        win = self.window_ms
        if not (isinstance(win, int) and not isinstance(win, bool) and 10 <= win <= MAX_WINDOW_MS):
            p.add(f"{where}.window_ms", win, f"must be an integer in [10, {MAX_WINDOW_MS}]")
        if ok:
            check_loop_speed(p, f"{where}.bandwidth_rad_s", self.bandwidth_rad_s, self.tau_b_ms)
        total = 0
        for k, w in enumerate(self.capture_ms):
            good = isinstance(w, tuple | list) and len(w) == 2
            good = good and all(isinstance(x, int) and not isinstance(x, bool) for x in w)
            if not good or not (0 <= w[0] < w[1]):
                p.add(f"{where}.capture_ms[{k}]", w, "must be [start, end] with 0 <= start < end")
            else:
                total += w[1] - w[0]
        if total > MAX_CAPTURE_MS:
            p.add(f"{where}.capture_ms", list(self.capture_ms),
                  f"must keep at most {MAX_CAPTURE_MS} ms in all")  # fmt: skip
        if problems is None:
            p.raise_if_any()


@dataclass
class SegmentTrace:
    """Every millisecond of the capture windows: ``t_ms`` (N,), ``u_bus_v`` and
    ``p_b_kw`` (N, G)."""

    t_ms: list[np.ndarray] = field(default_factory=list)
    u_bus_v: list[np.ndarray] = field(default_factory=list)
    p_b_kw: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.t_ms:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0)), np.zeros((0, 0))
        return (np.concatenate(self.t_ms), np.concatenate(self.u_bus_v, axis=0),
                np.concatenate(self.p_b_kw, axis=0))  # fmt: skip


class DeviceFleet:
    """Batched averaged converters of G GERs.

    Args:
        params: shared parameters.
        p_bn_kw: (G,) B-layer ratings; each GER's DC link is ``C = 2 j_per_kw P_BN / u^2``.
        p_r_kw, p_x_kw, p_u_kw: (G,) initial port powers into the bus, kW (the fleet starts
            in the steady state they define).
    """

    N, M = 9, 5

    def __init__(self, params: DeviceParams, p_bn_kw: np.ndarray, p_r_kw: np.ndarray,
                 p_x_kw: np.ndarray, p_u_kw: np.ndarray) -> None:  # fmt: skip
        params.validate()
        p_bn_kw = np.asarray(p_bn_kw, dtype=float)
        if np.any(~np.isfinite(p_bn_kw)) or np.any(p_bn_kw <= 0):
            raise ConfigError([f"p_bn_kw = {p_bn_kw.tolist()} must be finite and > 0"])
        self.p = params
        g = p_bn_kw.size
        self.g = g
        self.p_bn_w = p_bn_kw * 1000.0
        self.c_f = 2.0 * params.j_per_kw * p_bn_kw / params.u_bus_v**2  # (G,) F
        self.w_ref = 0.5 * self.c_f * params.u_bus_v**2  # (G,) J
        w = params.bandwidth_rad_s
        self.kp, self.ki = 2 * w, w * w
        self.a = {False: self._a(False), True: self._a(True)}
        self._disc: dict[tuple[bool, int], tuple[np.ndarray, np.ndarray]] = {}
        self._win: tuple[np.ndarray, np.ndarray] | None = None
        self.x = np.zeros((g, self.N))
        self.set_steady(p_r_kw, p_x_kw, p_u_kw)
        # Accumulators, J (taken and reset by the caller).
        self.pos_j = np.zeros(g)  # B-layer energy into the bus while discharging
        self.neg_j = np.zeros(g)  # ... while charging (<= 0)
        self.r_j = np.zeros(g)
        self.x_j = np.zeros(g)
        self.u_j = np.zeros(g)
        self.u_min = np.full(g, params.u_bus_v)
        self.u_max = np.full(g, params.u_bus_v)
        self.saturated_ms = 0
        self.stepped_ms = 0
        self.t_ms = 0
        self.trace = SegmentTrace()

    def set_steady(self, p_r_kw: np.ndarray, p_x_kw: np.ndarray, p_u_kw: np.ndarray) -> None:
        """Put every GER in the steady state of these port powers (kW into the bus): the
        bus at its rated voltage, the B-layer taking the balance."""
        pr, px, pu = (np.asarray(v, dtype=float) * 1000.0 for v in (p_r_kw, p_x_kw, p_u_kw))
        self.x[:] = 0.0
        self.x[:, 0] = self.w_ref
        self.x[:, 2] = -(pr + px + pu)
        self.x[:, 1] = self.x[:, 2] / self.ki
        self.x[:, 3], self.x[:, 4] = pr, px

    # ------------------------------------------------------------------ matrices

    def _a(self, saturated: bool) -> np.ndarray:
        n, m = self.N, self.M
        a = np.zeros((n + m, n + m))
        tb, tr = self.p.tau_b_ms / 1000, self.p.tau_r_ms / 1000
        iw, ipr, ipx, ipu, isat = n, n + 1, n + 2, n + 3, n + 4
        a[0, 2] = a[0, 3] = a[0, 4] = a[0, ipu] = 1.0
        if not saturated:
            a[1, iw], a[1, 0] = 1.0, -1.0
            a[2, iw], a[2, 0], a[2, 1] = self.kp / tb, -self.kp / tb, self.ki / tb
        else:
            a[2, isat] = 1.0 / tb
        a[2, 2] = -1.0 / tb
        a[3, 3], a[3, ipr] = -1.0 / tr, 1.0 / tr
        a[4, 4], a[4, ipx] = -1.0 / tr, 1.0 / tr
        a[5, 2] = a[6, 3] = a[7, 4] = a[8, ipu] = 1.0
        return a

    def _step(self, sat: bool, h: int) -> tuple[np.ndarray, np.ndarray]:
        key = (sat, h)
        if key not in self._disc:
            self._disc[key] = discretise(self.a[sat], self.N, h)
        return self._disc[key]

    def _window(self) -> tuple[np.ndarray, np.ndarray]:
        """Phi(j ms) and Gamma(j ms) for j = 1..window_ms, (k, N, N) and (k, N, M)."""
        if self._win is None:
            self._win = window_powers(*self._step(False, 1), self.p.window_ms)
        return self._win

    # ------------------------------------------------------------------ outputs

    def pi_output(self, x: np.ndarray) -> np.ndarray:
        """The B-layer's power reference, W, for states (G, N) or (G, k, N)."""
        w_ref = self.w_ref if x.ndim == 2 else self.w_ref[:, None]
        return np.asarray(self.kp * (w_ref - x[..., 0]) + self.ki * x[..., 1])

    def u_bus(self, x: np.ndarray | None = None) -> np.ndarray:
        """Bus voltage, V, for states (G, N) or (G, k, N) (default: now)."""
        x = self.x if x is None else x
        c = self.c_f if x.ndim == 2 else self.c_f[:, None]
        return np.asarray(np.sqrt(2.0 * np.maximum(x[..., 0], 0.0) / c))

    def bus_energy_j(self) -> np.ndarray:
        """(G,) J stored in the DC links now."""
        return np.asarray(self.x[:, 0].copy())

    def p_b_kw(self) -> np.ndarray:
        """(G,) kW, the B-layer's power into the bus now."""
        return np.asarray(self.x[:, 2] / 1000.0)

    # ------------------------------------------------------------------ advance

    def segment(
        self, h_ms: int, p_r_kw: np.ndarray, p_x_kw: np.ndarray, p_u_kw: np.ndarray
    ) -> None:
        """Advance ``h_ms`` with constant inputs (into the bus, kW) set at the start."""
        if h_ms <= 0:
            return
        u = np.zeros((self.g, self.M))
        u[:, 0] = self.w_ref
        u[:, 1], u[:, 2], u[:, 3] = p_r_kw * 1000.0, p_x_kw * 1000.0, p_u_kw * 1000.0
        t0, t1 = self.t_ms, self.t_ms + h_ms
        cuts = {t0, t1}
        for a, b in self.p.capture_ms:
            cuts.update(c for c in (a, b) if t0 < c < t1)
        edges = sorted(cuts)
        for a, b in itertools.pairwise(edges):
            keep = any(c0 <= a and b <= c1 for c0, c1 in self.p.capture_ms)
            self._run(b - a, u, keep)

    def _run(self, h_ms: int, u: np.ndarray, keep: bool) -> None:
        pw, acc = self._window()
        remaining = h_ms
        while remaining > 0:
            k = min(remaining, self.p.window_ms)
            xs = np.einsum("kij,gj->gki", pw[:k], self.x) + np.einsum("kij,gj->gki", acc[:k], u)
            sat = bool(np.any(np.abs(self.pi_output(xs)) > self.p_bn_w[:, None]))
            if sat:
                xs = self._stepped(k, u)
            if keep:
                t = self.t_ms + np.arange(1, k + 1, dtype=np.int64)
                self.trace.t_ms.append(t)
                self.trace.u_bus_v.append(self.u_bus(xs).T.copy())
                self.trace.p_b_kw.append(xs[:, :, 2].T / 1000.0)
            self._book(xs)
            self.t_ms += k
            remaining -= k
            if remaining > 0 and not sat and not keep:
                phi, gam = self._step(False, remaining)
                x1 = self.x @ phi.T + u @ gam.T
                self._book(x1[:, None, :])
                self.t_ms += remaining
                remaining = 0

    def _stepped(self, k: int, u: np.ndarray) -> np.ndarray:
        """``k`` millisecond steps with the saturation decided every step, (G, k, N)."""
        out = np.empty((self.g, k, self.N))
        x = self.x
        phi0, gam0 = self._step(False, 1)
        phi1, gam1 = self._step(True, 1)
        for j in range(k):
            ref = self.pi_output(x)
            sat = np.abs(ref) > self.p_bn_w
            x_free = x @ phi0.T + u @ gam0.T
            if np.any(sat):
                uu = u.copy()
                uu[:, 4] = np.sign(ref) * self.p_bn_w
                x_sat = x @ phi1.T + uu @ gam1.T
                x = np.where(sat[:, None], x_sat, x_free)
                self.saturated_ms += 1
            else:
                x = x_free
            out[:, j] = x
        self.stepped_ms += k
        return out

    def _book(self, xs: np.ndarray) -> None:
        """Take the states (G, k, N) of the next k instants: energies, u_bus extremes."""
        prev = np.concatenate([self.x[:, None, :], xs[:, :-1, :]], axis=1)
        p0, p1 = prev[..., 2], xs[..., 2]
        dq = xs[..., 5] - prev[..., 5]
        pos = discharge_part(p0, p1, dq)
        self.pos_j += pos.sum(axis=1)
        self.neg_j += (dq - pos).sum(axis=1)
        last = xs[:, -1, :]
        self.r_j += last[:, 6] - self.x[:, 6]
        self.x_j += last[:, 7] - self.x[:, 7]
        self.u_j += last[:, 8] - self.x[:, 8]
        u = self.u_bus(xs)
        self.u_min = np.minimum(self.u_min, u.min(axis=1))
        self.u_max = np.maximum(self.u_max, u.max(axis=1))
        self.x = last.copy()
        self.x[:, 5:] = 0.0  # the integrals restart at every step: no loss of precision

    def take_energy_j(self) -> dict[str, np.ndarray]:
        """The energies since the last call, J (G,), and reset: ``pos``/``neg`` (B-layer
        into the bus, split by sign), ``r``, ``x``, ``u`` (ports and U-layer into the bus)."""
        out = {"pos": self.pos_j, "neg": self.neg_j, "r": self.r_j, "x": self.x_j, "u": self.u_j}
        self.pos_j, self.neg_j = np.zeros(self.g), np.zeros(self.g)
        self.r_j, self.x_j, self.u_j = np.zeros(self.g), np.zeros(self.g), np.zeros(self.g)
        return out

    def take_u_extremes(self) -> tuple[np.ndarray, np.ndarray]:
        """(u_min, u_max) (G,) V since the last call, and reset to the present voltage."""
        out = (self.u_min, self.u_max)
        now = self.u_bus()
        self.u_min, self.u_max = now.copy(), now.copy()
        return out
