"""The five-layer GER as data: nodes (the DC bus and the external ports) and converters.

Section 2 of the paper, Fig. 3.  Our reading of the text (Fig. 3 itself is not in it):

* R-layer: ``C3`` bus-A1 (AC 320 V, PQ), ``C4`` bus-A2 (AC 320 V, PQ), ``C5`` bus-D1 (DC
  700 V, P), ``C6`` bus-D2 (DC 850 V, P);
* F-layer: ``C1`` A2-D1 (AC/DC, PQ) and ``C2`` D1-D2 (DC/DC, P): forwarding from the AC
  system at A2 to the DC system at D2 runs through C1 and C2 without touching the bus;
* B-layer: the buffer's DC/DC converter, which holds ``u_bus``;
* U-layer and M-layer: one port each, here the U-layer's power into the bus.

This is the one reading in which both fallbacks of Fig. 4 hold: with C4 faulted, A2-to-bus
routing continues through C1 and C5; with C1 faulted while forwarding, through C4 and C5
(and C2).  The external systems hold their ports' voltages (V/f at DER_2's AC port, U at
DER_3's and DER_4's DC ports), as the paper assumes; we model each as a stiff source behind
a small Thevenin resistance, so a port voltage moves a little with its power.

Everything here is data: add or remove ports and converters (a pure-DC GER, more buffers).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ger_abm.device.linear import check_loop_speed
from ger_abm.errors import Problems

LAYERS = ("R", "F", "B", "U", "M")
MODES = ("PQ", "P", "V/f", "U")


@dataclass(frozen=True)
class NodeSpec:
    """A voltage node: the DC bus or an external port.

    Attributes:
        name: e.g. ``"bus"``, ``"A1"``, ``"D1"``.
        kind: ``"bus"``, ``"dc"`` or ``"ac"``.
        v_rated_v: rated voltage, V (phase to phase for AC).
        r_th_ohm: Thevenin resistance of the external system (ports only), ohm.
        former: who holds the voltage, e.g. ``"B-layer"``, ``"DER_3 (U)"``.
    """

    name: str
    kind: str
    v_rated_v: float
    r_th_ohm: float = 0.05
    former: str = ""


@dataclass(frozen=True)
class ConverterSpec:
    """An averaged converter between two nodes; its power flows from ``a`` to ``b``.

    Attributes:
        name: e.g. ``"C4"``.
        layer: one of R, F, B, U, M.
        a, b: node names.
        rating_kw: kW.
        tau_ms: time constant of its first-order power response, ms.
        mode: control mode (2.2.2): ``"PQ"``, ``"P"``, ``"V/f"`` or ``"U"``.
    """

    name: str
    layer: str
    a: str
    b: str
    rating_kw: float
    tau_ms: float = 5.0
    mode: str = "P"


@dataclass(frozen=True)
class BufferSpec:
    """One B-layer buffer (storage and its DC/DC converter to the bus).

    Attributes:
        name: e.g. ``"B1"``.
        p_bn_kw: the converter's rating, kW.
        e_init_kwh, e_min_kwh, e_max_kwh: energy now and its bounds, kWh.
        eta_ch, eta_dis: charge and discharge efficiencies, (0, 1].
    """

    name: str
    p_bn_kw: float
    e_init_kwh: float = 25.0
    e_min_kwh: float = 10.0
    e_max_kwh: float = 40.0
    eta_ch: float = 0.9
    eta_dis: float = 0.9


@dataclass(frozen=True)
class GerDeviceSpec:
    """One GER's device model.

    Attributes:
        nodes: the bus and the ports.
        converters: R-, F-, U- and M-layer converters (the B-layer is ``buffer``).
        c_dc_f: DC-link capacitance, F (about 10 J per kW of B-layer rating, SPEC-NOTES).
        p_bn_kw: B-layer converter rating, kW.
        tau_b_ms: the B-layer's inner power loop, ms.
        bandwidth_rad_s: natural frequency of the bus voltage loop (PI on the stored energy,
            critically damped), rad/s.
        e_init_kwh, e_min_kwh, e_max_kwh, eta_ch, eta_dis: the buffer.
        buffers: B-layer buffers in parallel (the paper's expansibility); when given, they
            replace the single buffer above (``p_bn_kw`` and the energy fields).  They share
            the bus-voltage loop's power in proportion to their ratings (current sharing),
            so the B-layer's rating is their sum.
    """

    nodes: tuple[NodeSpec, ...]
    converters: tuple[ConverterSpec, ...]
    c_dc_f: float = 4.4e-3
    p_bn_kw: float = 80.0
    tau_b_ms: float = 1.0
    bandwidth_rad_s: float = 300.0
    e_init_kwh: float = 25.0
    e_min_kwh: float = 10.0
    e_max_kwh: float = 40.0
    eta_ch: float = 0.9
    eta_dis: float = 0.9
    name: str = "GER"
    extra: dict[str, object] = field(default_factory=dict)
    buffers: tuple[BufferSpec, ...] = ()

    @property
    def bus(self) -> NodeSpec:
        return next(n for n in self.nodes if n.kind == "bus")

    @property
    def buffer_list(self) -> tuple[BufferSpec, ...]:
        """The B-layer's buffers: ``buffers``, or the one of the scalar fields."""
        if self.buffers:
            return self.buffers
        return (BufferSpec("B", self.p_bn_kw, self.e_init_kwh, self.e_min_kwh, self.e_max_kwh,
                           self.eta_ch, self.eta_dis),)  # fmt: skip

    @property
    def p_b_rating_kw(self) -> float:
        """The B-layer's total rating, kW."""
        return float(sum(b.p_bn_kw for b in self.buffer_list))

    def validate(self) -> None:
        """Every problem at once, naming the culprit."""
        p = Problems(f"GerDeviceSpec {self.name!r}")
        names = [n.name for n in self.nodes]
        if sum(n.kind == "bus" for n in self.nodes) != 1:
            p.add("nodes", names, "must hold exactly one node of kind 'bus'")
        for n in self.nodes:
            if n.kind not in ("bus", "dc", "ac"):
                p.add(f"nodes[{n.name}].kind", n.kind, "must be 'bus', 'dc' or 'ac'")
            if not n.v_rated_v > 0:
                p.add(f"nodes[{n.name}].v_rated_v", n.v_rated_v, "must be > 0")
            if n.kind != "bus" and not n.r_th_ohm >= 0:
                p.add(f"nodes[{n.name}].r_th_ohm", n.r_th_ohm, "must be >= 0")
        if len(set(names)) != len(names):
            p.add("nodes", names, "must have distinct names")
        conv_names = [c.name for c in self.converters]
        if len(set(conv_names)) != len(conv_names):
            p.add("converters", conv_names, "must have distinct names")
        touched: set[str] = set()
        for c in self.converters:
            w = f"converters[{c.name}]"
            for end in (c.a, c.b):
                if end not in names:
                    p.add(f"{w}.a/b", end, f"is not a node (nodes: {names})")
                touched.add(end)
            if c.a == c.b:
                p.add(f"{w}.a/b", (c.a, c.b), "must join two different nodes")
            if not c.rating_kw > 0:
                p.add(f"{w}.rating_kw", c.rating_kw, "must be > 0")
            if not c.tau_ms > 0:
                p.add(f"{w}.tau_ms", c.tau_ms, "must be > 0")
            if c.layer not in LAYERS:
                p.add(f"{w}.layer", c.layer, f"must be one of {LAYERS}")
            if c.mode not in MODES:
                p.add(f"{w}.mode", c.mode, f"must be one of {MODES}")
        for n in self.nodes:
            if n.kind != "bus" and n.name not in touched:
                p.add(f"nodes[{n.name}]", "unconnected", "no converter connects this port")
        if not self.c_dc_f > 0:
            p.add("c_dc_f", self.c_dc_f, "must be > 0")
        bnames = [b.name for b in self.buffer_list]
        if len(set(bnames)) != len(bnames):
            p.add("buffers", bnames, "must have distinct names")
        for b in self.buffer_list:
            w = f"buffers[{b.name}]." if self.buffers else ""
            if not b.p_bn_kw > 0:
                p.add(f"{w}p_bn_kw", b.p_bn_kw, "must be > 0")
            if not b.e_min_kwh <= b.e_init_kwh <= b.e_max_kwh or b.e_min_kwh >= b.e_max_kwh:
                p.add(f"{w}e_init_kwh", b.e_init_kwh, f"must lie in [{b.e_min_kwh}, {b.e_max_kwh}]")
            for f in ("eta_ch", "eta_dis"):
                if not 0 < getattr(b, f) <= 1:
                    p.add(f"{w}{f}", getattr(b, f), "must lie in (0, 1]")
        if not (self.tau_b_ms > 0 and self.bandwidth_rad_s > 0):
            p.add("tau_b_ms/bandwidth_rad_s", (self.tau_b_ms, self.bandwidth_rad_s), "must be > 0")
        else:
            check_loop_speed(p, "bandwidth_rad_s", self.bandwidth_rad_s, self.tau_b_ms)
        p.raise_if_any()


def paper_ger(
    name: str = "DER_1",
    u_bus_v: float = 600.0,
    ratings_kw: float = 80.0,
    c_dc_f: float | None = None,
    **buffer: float,
) -> GerDeviceSpec:
    """The GER of Fig. 3 with the Table 4 voltages.

    ``c_dc_f`` defaults to 10 J per kW of B-layer rating at the rated bus voltage (SPEC-NOTES:
    about 4.4 mF at 600 V for 80 kW).
    """
    p_bn = float(buffer.pop("p_bn_kw", ratings_kw))
    c = c_dc_f if c_dc_f is not None else 2 * 10.0 * p_bn / u_bus_v**2
    nodes = (
        NodeSpec("bus", "bus", u_bus_v, former="B-layer (u_bus control)"),
        NodeSpec("A1", "ac", 320.0, 0.02, "DER_1 grid (V/f)"),
        NodeSpec("A2", "ac", 320.0, 0.02, "DER_2 (V/f)"),
        NodeSpec("D1", "dc", 700.0, 0.05, "DER_3 (U)"),
        NodeSpec("D2", "dc", 850.0, 0.05, "DER_4 (U)"),
    )
    conv = (
        ConverterSpec("C1", "F", "A2", "D1", ratings_kw, 5.0, "PQ"),
        ConverterSpec("C2", "F", "D1", "D2", ratings_kw, 5.0, "P"),
        ConverterSpec("C3", "R", "A1", "bus", ratings_kw, 5.0, "PQ"),
        ConverterSpec("C4", "R", "A2", "bus", ratings_kw, 5.0, "PQ"),
        ConverterSpec("C5", "R", "D1", "bus", ratings_kw, 5.0, "P"),
        ConverterSpec("C6", "R", "D2", "bus", ratings_kw, 5.0, "P"),
    )
    spec = GerDeviceSpec(nodes=nodes, converters=conv, c_dc_f=c, p_bn_kw=p_bn, name=name, **buffer)  # type: ignore[arg-type]
    spec.validate()
    return spec
