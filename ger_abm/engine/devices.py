"""The converter-integration process with the device model on (the issue "GER device model").

:class:`DeviceLevelFleet` keeps :class:`~ger_abm.engine.fleet.Fleet`'s interface, so the
engine's processes do not change; only how the powers become buffer energy does:

* the 15-min and 3-min decisions (MMPC port powers, FCS compensation, the grid port) are
  the R-layer converters' setpoints, reached with their first-order response;
* the U-layer's power (plan + real-time variation) enters the DC bus directly;
* the B-layer's PI holds ``u_bus`` and its *actual* power, integrated at 1 ms around every
  change (:class:`~ger_abm.device.fleet.DeviceFleet`), drives the buffer energy through
  (6)-(7).

The run starts in the steady state of the first dispatch (the converters at their first
setpoints, the bus at its rated voltage), not with a step from zero.

Where the buffer cannot follow (rating or energy bounds) the same curtailment as at the
energy level is applied, at the U-layer, before the bus sees it, so the B-layer is asked
for no more than it can give.  A transient may still carry a buffer a hair past a bound
(the energy-level prediction ignores the converters' lag); the energy is clipped there and
the difference booked as curtailment, counted in ``bound_clip_kwh``.

The ledger gains the DC links' stored energy: ``u_in + port_in + ext_in = stored +
bus_stored + losses + curtailed``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ger_abm.control._checks import FloatArray
from ger_abm.device.fleet import J_PER_KWH, DeviceFleet, DeviceParams
from ger_abm.engine.fleet import KWMS_PER_KWH, Fleet


@dataclass
class DeviceLevelFleet(Fleet):
    """:class:`Fleet` with the batched device model between the decisions and the buffers.

    Attributes:
        params: the device parameters.
        device: the batched converters and buses.
        u_t_ms: end of each variation sample, ms.
        u_lo_v, u_hi_v: per sample, every GER's lowest and highest u_bus, V.
        u_end_v: every GER's u_bus at the end of each sample, V.
        bound_clip_kwh: (n,) energy clipped back onto [E_min, E_max] after transients.
    """

    params: DeviceParams = field(default_factory=DeviceParams)
    device: DeviceFleet = field(init=False)
    u_t_ms: list[int] = field(init=False, default_factory=list)
    u_lo_v: list[FloatArray] = field(init=False, default_factory=list)
    u_hi_v: list[FloatArray] = field(init=False, default_factory=list)
    u_end_v: list[FloatArray] = field(init=False, default_factory=list)
    bound_clip_kwh: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        z = np.zeros(self.n)
        self.device = DeviceFleet(self.params, self.p_bn, z, z, z)
        self.bound_clip_kwh = np.zeros(self.n)
        self._started = False
        self.wall_s = 0.0  # wall time spent in the device model, s

    def set_p_bn(self, p_bn: FloatArray) -> None:
        """The buffers' ratings now, kW, and the B-layers' saturation with them (the DC
        links keep the capacitance of their rated design)."""
        super().set_p_bn(p_bn)
        self.device.p_bn_w = self.p_bn * 1000.0

    def bus_stored_kwh(self) -> FloatArray:
        """(n,) kWh, energy stored in the DC links since the start (at the rated voltage)."""
        return np.asarray((self.device.bus_energy_j() - self.device.w_ref) / J_PER_KWH)

    def advance(self, t_ms: int) -> None:
        """Integrate the device model sample by sample from the last time to ``t_ms``."""
        if not self._moves_to(t_ms):
            return
        wall0 = time.perf_counter()
        dt = self.sample_ms
        starts, ends, w, dp = self._pieces(t_ms)
        ports, ext = self.port_in(), self.ext
        demand = self.buffer_demand(dp, ports)
        p_b = self._deliverable(demand, w)
        curtail = p_b - demand  # (S, n) kW, > 0 spilled
        dev = self.device
        if not self._started:  # the run starts in the steady state of its first dispatch
            dev.set_steady(ports, ext, self.p_u_plan + dp[0] - curtail[0])
            self._started = True
        for s in range(w.size):
            dev.segment(int(w[s]), ports, ext, self.p_u_plan + dp[s] - curtail[s])
            if ends[s] == starts[s] + dt:  # a sample ends here
                lo, hi = dev.take_u_extremes()
                self.u_t_ms.append(int(self.block_t0 + ends[s]))
                self.u_lo_v.append(lo)
                self.u_hi_v.append(hi)
                self.u_end_v.append(dev.u_bus())
        e = dev.take_energy_j()
        pos, neg = e["pos"], e["neg"]
        drain = (pos / self.eta_dis + neg * self.eta_ch) / J_PER_KWH
        e_new = self.e_b - drain
        e_clip = np.clip(e_new, self.e_min, self.e_max)
        led = self.ledger
        wcol = w[:, None]
        u_plan_kwh = (wcol * (self.p_u_plan + dp)).sum(axis=0) / KWMS_PER_KWH
        led.u_in += u_plan_kwh
        led.port_in += e["r"] / J_PER_KWH
        led.ext_in += e["x"] / J_PER_KWH
        led.losses += (pos * (1.0 / self.eta_dis - 1.0) - neg * (1.0 - self.eta_ch)) / J_PER_KWH
        # What the U-layer really exchanged with the bus, against its plan: the curtailment;
        # a clip onto a bound is booked there too.
        led.curtailed += u_plan_kwh - e["u"] / J_PER_KWH - (e_clip - e_new)
        self.bound_clip_kwh += np.abs(e_clip - e_new)
        self.e_b = e_clip
        self.acc_p_b += pos + neg  # 1 J = 1 kW ms
        self.acc_dp += (wcol * dp).sum(axis=0)
        self.acc_ms += int(w.sum())
        self.t_last = t_ms
        self.wall_s += time.perf_counter() - wall0

    def u_bus_series(self) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray]:
        """(t_ms (S,), u_min, u_max, u_end (S, n)): u_bus per variation sample, V."""
        if not self.u_t_ms:
            z = np.zeros((0, self.n))
            return np.zeros(0, dtype=np.int64), z, z, z
        return (np.array(self.u_t_ms, dtype=np.int64), np.array(self.u_lo_v),
                np.array(self.u_hi_v), np.array(self.u_end_v))  # fmt: skip
