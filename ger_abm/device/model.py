"""Averaged converters, the DC bus in its energy form, and their exact integration at 1 ms.

State of one GER (SI units: J, W, s)::

    W      bus energy C u_bus^2 / 2                      (SPEC-NOTES' energy form of (1))
    z      integral of the B-layer's energy error
    p_b    B-layer power into the bus (first-order inner loop, tau_b)
    p_k    each converter's power from its node a to its node b (first-order, tau_k)
    q_*    running integrals of p_b, every p_k and the U-layer power (the energy ledger)

    dW/dt   = p_b + p_U + sum_k s_k p_k          s_k = +1 into the bus, -1 out, 0 elsewhere
    dz/dt   = W_ref - W
    dp_b/dt = (clip(Kp (W_ref - W) + Ki z, +-P_BN) - p_b) / tau_b
    dp_k/dt = (p_set_k - p_k) / tau_k

The B-layer's PI acts on the stored energy (u^2 control), which makes the model linear
between events; Kp = 2 w, Ki = w^2 (critically damped at ``bandwidth_rad_s``).  Between two
events the inputs are constant, so ``x(t + h) = Phi(h) x(t) + Gamma(h) u`` exactly
(``scipy.linalg.expm`` of the augmented matrix).  After an event the trajectory is
evaluated at every millisecond, vectorised through the powers of ``Phi(1 ms)``, until it has
settled; then it jumps to the next event in one step.  Where the PI would exceed P_BN, that
stretch is stepped millisecond by millisecond in the saturated mode (integrator frozen).
:meth:`DeviceModel.advance_naive` steps every millisecond in Python: the reference.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from ger_abm.device.linear import discharge_part, discretise, window_powers
from ger_abm.device.spec import GerDeviceSpec
from ger_abm.errors import ConfigError

J_PER_KWH = 3.6e6
_WINDOW = 400  # ms evaluated at 1 ms after an event before a settling check


@dataclass
class Route:
    """A transfer the GER carries: ``p_kw`` from node ``src`` to node ``dst`` along ``path``
    (converter names with direction +1 = a->b, -1 = b->a)."""

    name: str
    src: str
    dst: str
    p_kw: float
    path: list[tuple[str, int]] = field(default_factory=list)


class DeviceModel:
    """One GER's averaged converters and DC bus.

    Args:
        spec: the device; validated here.
        record: keep the 1 ms trajectory (``trace``).
    """

    def __init__(self, spec: GerDeviceSpec, record: bool = True) -> None:
        spec.validate()
        self.spec = spec
        self.conv = list(spec.converters)
        self.k_of = {c.name: k for k, c in enumerate(self.conv)}
        self.nodes = {n.name: n for n in spec.nodes}
        bus = spec.bus.name
        self.bus = bus
        K = len(self.conv)
        self.K = K
        self.n = 5 + 2 * K
        self.m = K + 3
        w = spec.bandwidth_rad_s
        self.kp, self.ki = 2.0 * w, w * w
        self.w_ref = 0.5 * spec.c_dc_f * spec.bus.v_rated_v**2
        self.s_bus = np.array([(c.b == bus) - (c.a == bus) for c in self.conv], dtype=float)
        self.tau = np.array([c.tau_ms / 1000.0 for c in self.conv])
        self.rating_w = np.array([c.rating_kw * 1000.0 for c in self.conv])
        self.a_mat = {False: self._a(False), True: self._a(True)}
        self._disc: dict[tuple[bool, int], tuple[np.ndarray, np.ndarray]] = {}
        self._powers: tuple[np.ndarray, np.ndarray] | None = None
        # state
        self.x = np.zeros(self.n)
        self.x[0] = self.w_ref
        self.t_ms = 0
        self.p_set = np.zeros(K)
        self.p_u_w = 0.0
        self.failed: set[str] = set()
        self.routes: dict[str, Route] = {}
        self.log: list[tuple[int, str]] = []
        bufs = spec.buffer_list
        self.e_buf_kwh = np.array([b.e_init_kwh for b in bufs])
        self.share = np.array([b.p_bn_kw for b in bufs]) / spec.p_b_rating_kw
        self.eta_ch = np.array([b.eta_ch for b in bufs])
        self.eta_dis = np.array([b.eta_dis for b in bufs])
        self.pb_pos_j = 0.0
        self.pb_neg_j = 0.0
        self.record = record
        self.trace: dict[str, list[np.ndarray]] = {"t_ms": [], "x": []}
        if record:
            self._trace(np.array([0]), self.x[None, :])

    # ---------------------------------------------------------------- linear system
    def _a(self, saturated: bool) -> np.ndarray:
        K, n, m = self.K, self.n, self.m
        a = np.zeros((n + m, n + m))
        iw, iz, ib = 0, 1, 2
        pk = slice(3, 3 + K)
        iqb, qk, iqu = 3 + K, slice(4 + K, 4 + 2 * K), 4 + 2 * K
        uw, us, iu, isat = n, slice(n + 1, n + 1 + K), n + 1 + K, n + 2 + K
        tb = self.spec.tau_b_ms / 1000.0
        a[iw, ib] = 1.0
        a[iw, iu] = 1.0
        a[iw, pk] = self.s_bus
        if not saturated:
            a[iz, uw], a[iz, iw] = 1.0, -1.0
            a[ib, uw], a[ib, iw], a[ib, iz] = self.kp / tb, -self.kp / tb, self.ki / tb
        else:
            a[ib, isat] = 1.0 / tb
        a[ib, ib] = -1.0 / tb
        a[pk, pk] = np.diag(-1.0 / self.tau)
        a[pk, us] = np.diag(1.0 / self.tau)
        a[iqb, ib] = 1.0
        a[qk, pk] = np.eye(K)
        a[iqu, iu] = 1.0
        return a

    def _step(self, saturated: bool, h_ms: int) -> tuple[np.ndarray, np.ndarray]:
        key = (saturated, h_ms)
        if key not in self._disc:
            self._disc[key] = discretise(self.a_mat[saturated], self.n, h_ms)
        return self._disc[key]

    def _window_ops(self) -> tuple[np.ndarray, np.ndarray]:
        """Phi(1 ms)^k and sum_{j<k} Phi^j Gamma for k = 1.._WINDOW."""
        if self._powers is None:
            self._powers = window_powers(*self._step(False, 1), _WINDOW)
        return self._powers

    def inputs(self, p_b_sat_w: float = 0.0) -> np.ndarray:
        u = np.zeros(self.m)
        u[0] = self.w_ref
        u[1 : 1 + self.K] = self.p_set
        u[1 + self.K] = self.p_u_w
        u[2 + self.K] = p_b_sat_w
        return u

    def pi_output(self, x: np.ndarray) -> np.ndarray:
        """The B-layer's power reference (before its rating), W; x is (..., n)."""
        return self.kp * (self.w_ref - x[..., 0]) + self.ki * x[..., 1]

    # ---------------------------------------------------------------- integration
    def advance(self, t_ms: int) -> None:
        """Integrate exactly up to ``t_ms``: 1 ms evaluation after events, jumps once settled."""
        if t_ms < self.t_ms:
            raise ValueError(f"advance to {t_ms} ms but the device is at {self.t_ms} ms")
        u = self.inputs()
        p_bn = self.spec.p_b_rating_kw * 1000.0
        while self.t_ms < t_ms:
            left = t_ms - self.t_ms
            pw, acc = self._window_ops()
            k = min(left, _WINDOW)
            xs = np.einsum("kij,j->ki", pw[:k], self.x) + acc[:k] @ u  # (k, n)
            ref = self.pi_output(xs)
            over = np.flatnonzero(np.abs(ref) > p_bn)
            if over.size:
                k = int(over[0])  # exact up to the millisecond before saturation
                if k:
                    self._accept(xs[:k])
                self._saturated_ms(t_ms)
                continue
            self._accept(xs)
            if self.t_ms < t_ms and self._settled(u):
                self._jump(t_ms, u)

    def _settled(self, u: np.ndarray) -> bool:
        phi, gam = self._step(False, 1)
        dx = phi @ self.x + gam @ u - self.x
        dyn = slice(0, 3 + self.K)
        scale = np.maximum(np.abs(self.x[dyn]), 1.0)
        return bool(np.all(np.abs(dx[dyn]) <= 1e-12 * scale))

    def _jump(self, t_ms: int, u: np.ndarray) -> None:
        h = t_ms - self.t_ms
        phi, gam = self._step(False, h)
        x1 = phi @ self.x + gam @ u
        iqb = 3 + self.K
        self._book_buffer(self.x[2], x1[2], x1[iqb] - self.x[iqb])
        self.x = x1
        self.t_ms = t_ms
        if self.record:
            self._trace(np.array([t_ms]), x1[None, :])

    def _saturated_ms(self, t_ms: int) -> None:
        """Millisecond steps in the saturated mode while the PI asks more than P_BN."""
        p_bn = self.spec.p_b_rating_kw * 1000.0
        while self.t_ms < t_ms:
            ref = float(self.pi_output(self.x))
            sat = abs(ref) > p_bn
            phi, gam = self._step(sat, 1)
            x1 = phi @ self.x + gam @ self.inputs(np.sign(ref) * p_bn)
            self._accept(x1[None, :])
            if not sat:
                return

    def _accept(self, xs: np.ndarray) -> None:
        """Take the states of the next len(xs) milliseconds."""
        iqb = 3 + self.K
        prev = np.concatenate([self.x[None, :], xs[:-1]])
        self._book_buffer(prev[:, 2], xs[:, 2], xs[:, iqb] - prev[:, iqb])
        t = self.t_ms + np.arange(1, xs.shape[0] + 1)
        self.x = xs[-1].copy()
        self.t_ms = int(t[-1])
        if self.record:
            self._trace(t, xs)

    def _book_buffer(self, p0: np.ndarray, p1: np.ndarray, dq: np.ndarray) -> None:
        """Book steps' buffer energies ``dq`` (J, exact) into discharge and charge."""
        pos = float(discharge_part(p0, p1, dq).sum())
        neg = float(np.sum(dq)) - pos
        self.pb_pos_j += pos
        self.pb_neg_j += neg
        # Parallel buffers share the B-layer power in proportion to their ratings.
        self.e_buf_kwh -= self.share * (pos / self.eta_dis + neg * self.eta_ch) / J_PER_KWH

    @property
    def e_b_kwh(self) -> float:
        """The B-layer's stored energy, all buffers, kWh."""
        return float(self.e_buf_kwh.sum())

    def advance_naive(self, t_ms: int) -> None:
        """The reference: every millisecond in Python, saturation checked each step."""
        p_bn = self.spec.p_b_rating_kw * 1000.0
        while self.t_ms < t_ms:
            ref = float(self.pi_output(self.x))
            sat = abs(ref) > p_bn
            phi, gam = self._step(sat, 1)
            x1 = phi @ self.x + gam @ self.inputs(np.sign(ref) * p_bn)
            self._accept(x1[None, :])

    def _trace(self, t: np.ndarray, xs: np.ndarray) -> None:
        self.trace["t_ms"].append(t)
        self.trace["x"].append(xs.copy())

    # ---------------------------------------------------------------- readings
    def u_bus_v(self, x: np.ndarray | None = None) -> np.ndarray:
        x = self.x if x is None else x
        return np.sqrt(2.0 * np.maximum(x[..., 0], 0.0) / self.spec.c_dc_f)

    def node_power_w(self, x: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Power drawn from each external system, W (> 0: the system supplies the GER)."""
        x = self.x if x is None else x
        pk = x[..., 3 : 3 + self.K]
        out: dict[str, np.ndarray] = {}
        for name, node in self.nodes.items():
            if node.kind == "bus":
                continue
            sign = np.array([(c.a == name) - (c.b == name) for c in self.conv], dtype=float)
            out[name] = pk @ sign
        return out

    def port_voltage_v(self, x: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Each port's voltage behind its external system's Thevenin resistance, V."""
        out = {}
        for name, p in self.node_power_w(x).items():
            node = self.nodes[name]
            v = node.v_rated_v
            factor = np.sqrt(3.0) if node.kind == "ac" else 1.0  # AC: phase-to-phase
            out[name] = v - node.r_th_ohm * p / (factor * v)
        return out

    def traced(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_ms (N,), states (N, n)) of the recorded trajectory."""
        return np.concatenate(self.trace["t_ms"]), np.concatenate(self.trace["x"])

    # ---------------------------------------------------------------- control actions
    def set_u_layer(self, p_u_kw: float) -> None:
        """The U-layer's power into the bus (a step), kW."""
        self.p_u_w = float(p_u_kw) * 1000.0

    def set_route(self, name: str, src: str, dst: str, p_kw: float) -> Route:
        """Carry ``p_kw`` from node ``src`` to node ``dst``, along the cheapest healthy path."""
        for node in (src, dst):
            if node not in self.nodes:
                raise ConfigError([f"route {name!r}: node = {node!r} is not a node"])
        route = self.routes.get(name)
        if route is None or (route.src, route.dst) != (src, dst):
            route = Route(name, src, dst, float(p_kw))
            route.path = self._find_path(src, dst, keep=[])
            self.routes[name] = route
        route.p_kw = float(p_kw)
        self._apply_routes()
        return route

    def fail(self, converter: str) -> None:
        """Converter ``converter`` trips now: its power falls to zero at once."""
        if converter not in self.k_of:
            raise ConfigError(
                [f"fault: converter = {converter!r} is not a converter (have {sorted(self.k_of)})"]
            )
        k = self.k_of[converter]
        self.failed.add(converter)
        self.x[3 + k] = 0.0
        self.log.append((self.t_ms, f"{converter} faulted"))
        self._apply_routes()

    def reroute(self) -> None:
        """Move every route through a failed converter onto healthy idle ones (Fig. 4)."""
        for r in self.routes.values():
            if any(c in self.failed for c, _ in r.path):
                keep = [c for c, _ in r.path if c not in self.failed]
                old = "+".join(c for c, _ in r.path)
                r.path = self._find_path(r.src, r.dst, keep=keep)
                new = "+".join(c for c, _ in r.path)
                self.log.append(
                    (self.t_ms, f"route {r.name} ({r.src}->{r.dst}, {r.p_kw:g} kW): {old} -> {new}")
                )
        self._apply_routes()

    def _apply_routes(self) -> None:
        p = np.zeros(self.K)
        for r in self.routes.values():
            for c, d in r.path:
                p[self.k_of[c]] += d * r.p_kw * 1000.0
        for c in self.failed:
            p[self.k_of[c]] = 0.0
        self.p_set = np.clip(p, -self.rating_w, self.rating_w)

    def _find_path(self, src: str, dst: str, keep: list[str]) -> list[tuple[str, int]]:
        """Cheapest path: converters already on the route cost 0, idle ones 1, busy ones 3."""
        busy = {self.conv[k].name for k in np.flatnonzero(np.abs(self.p_set) > 1.0)}
        heap: list[tuple[float, int, str, list[tuple[str, int]]]] = [(0.0, 0, src, [])]
        seen: set[str] = set()
        count = 1
        while heap:
            cost, _, node, path = heapq.heappop(heap)
            if node == dst:
                return path
            if node in seen:
                continue
            seen.add(node)
            for c in self.conv:
                if c.name in self.failed or c.layer == "B":
                    continue
                for here, there, d in ((c.a, c.b, 1), (c.b, c.a, -1)):
                    if here == node and there not in seen:
                        step = 0.0 if c.name in keep else (3.0 if c.name in busy else 1.0)
                        heapq.heappush(heap, (cost + step, count, there, [*path, (c.name, d)]))
                        count += 1
        raise ConfigError(
            [
                f"route {src}->{dst}: no path through healthy converters (failed: {sorted(self.failed)})"
            ]
        )

    # ---------------------------------------------------------------- ledger
    def ledger_kwh(self, x0: np.ndarray, e0_kwh: float) -> dict[str, float]:
        """Energy since the state ``x0`` and buffer energy ``e0_kwh``, kWh."""
        K = self.K
        dq = self.x - x0
        conv_in = float(self.s_bus @ dq[4 + K : 4 + 2 * K]) / J_PER_KWH
        u_in = float(dq[4 + 2 * K]) / J_PER_KWH
        bus = float(dq[0]) / J_PER_KWH
        stored = self.e_b_kwh - e0_kwh
        q_b = float(dq[3 + K]) / J_PER_KWH
        losses = -q_b - stored
        return {
            "converters_in": conv_in, "u_layer_in": u_in, "bus_stored": bus,
            "buffer_stored": stored, "buffer_losses": losses,
            "residual": conv_in + u_in - bus - stored - losses,
        }  # fmt: skip
