"""Port set-points: control, ratings, headroom, agreements."""

from __future__ import annotations

import numpy as np

from ger_abm.engine.fleet import Fleet
from ger_abm.engine.ports import Ports


def _ports() -> tuple[Ports, Fleet, list[int]]:
    # 0 (master, grid port) - 1 - 2; edges (0, 1) and (1, 2).
    z = np.zeros(3)
    fleet = Fleet(e_b=z + 20, e_min=z + 10, e_max=z + 40, p_bn=z + 80, eta_ch=z + 0.9,
                  eta_dis=z + 0.9, edges=np.array([(0, 1), (1, 2)]), sample_ms=1000)  # fmt: skip
    calls: list[int] = []
    ports = Ports(fleet, [(0, 1), (1, 2)], masters=[True, False, False],
                  has_grid=[True, False, False], p_rn_kw=np.array([30.0, 20.0]), horizon=2,
                  before_change=lambda: calls.append(1))  # fmt: skip
    return ports, fleet, calls


def test_controller_ports_and_schedules() -> None:
    ports, fleet, _ = _ports()
    assert list(ports.controller) == [0, 1]  # the master end, else the first end
    assert ports.of_ger[0] == [("edge", 0, 1.0), ("grid", -1, 1.0)]
    assert ports.of_ger[1] == [("edge", 0, -1.0), ("edge", 1, 1.0)]
    ports.schedule(0, np.array([[50.0, -10.0], [5.0, 6.0]]))  # 50 kW: past P_RN = 30
    ports.schedule(2, np.array([[99.0, 99.0]]))  # GER 2 does not control edge 1
    ports.apply_slots(np.array([0, 0, 0]))
    np.testing.assert_array_equal(fleet.port_sched, [30.0, 0.0])
    np.testing.assert_array_equal(fleet.ext, [5.0, 0.0, 0.0])
    ports.apply_slots(np.array([1, 0, 0]))
    np.testing.assert_array_equal(fleet.port_sched, [-10.0, 0.0])


def test_headroom_and_agreements_never_pass_the_rating() -> None:
    ports, fleet, calls = _ports()
    fleet.port_sched[:] = [25.0, -5.0]  # 25 kW into GER 0 on edge 0; 5 kW into GER 2 on edge 1
    assert ports.headroom_kw(giver=1, receiver=0) == 5.0
    assert ports.headroom_kw(giver=0, receiver=1) == 55.0
    assert ports.headroom_kw(giver=1, receiver=2) == 15.0
    np.testing.assert_array_equal(ports.headroom_matrix(np.zeros(2)),
                                  [[0, 5, 0], [55, 0, 25], [0, 15, 0]])  # fmt: skip
    ports.agreed(by=1, giver=1, receiver=0, kw=12.0)  # GER 1 does not control edge 0
    assert fleet.port_comp[0] == 0.0 and not calls
    ports.agreed(by=0, giver=1, receiver=0, kw=12.0)  # the master does: trimmed to 5 kW
    assert fleet.port_comp[0] == 5.0 and ports.transfers[0, 1] == 5.0 and calls == [1]
    np.testing.assert_array_equal(ports.transfer_kw, [[5.0, 0.0], [0.0, 0.0]])  # b -> a on edge 0
    ports.agreed(by=1, giver=1, receiver=2, kw=4.0)  # GER 1 controls edge 1: a -> b
    np.testing.assert_array_equal(ports.transfer_kw, [[5.0, 0.0], [0.0, 4.0]])
    np.testing.assert_array_equal(ports.balance(), [-5.0, 5.0 + 4.0, -4.0])  # sent - received
    np.testing.assert_array_equal(ports.transfers, [[0, 5, 0], [0, 0, 0], [0, 4, 0]])
    assert fleet.port_comp[1] == -4.0  # into the edge's first GER
    fleet.port_comp[1] = 3.0
    ports.start_exchange_period(np.array([0]))  # GER 0's new period ends what it controls
    assert fleet.port_comp[0] == 0.0 and fleet.port_comp[1] == 3.0
    np.testing.assert_array_equal(ports.transfer_kw, [[0.0, 0.0], [0.0, 4.0]])  # edge 1 holds


def _schedule_port_by_port(ports: Ports, i: int, p_r: np.ndarray) -> None:
    """The reference: :meth:`Ports.schedule` as it was, one port at a time."""
    for row, (kind, k, sign) in enumerate(ports.of_ger[i]):
        if kind == "grid":
            ports.plan_ext[i] = p_r[row]
        elif ports.controller[k] == i:
            rn = ports.p_rn[k]
            ports.plan_sched[k] = np.minimum(np.maximum(sign * p_r[row], -rn), rn)


def test_schedules_are_set_as_port_by_port_bit_for_bit() -> None:
    """On a random meshed network with masters and grid ports, every GER's plan (signed
    zeros, ratings passed, NaN) sets the schedules a port-at-a-time loop sets, to the bit."""
    import networkx as nx

    rng = np.random.default_rng(12)
    g = nx.connected_watts_strogatz_graph(40, 4, 0.3, seed=12)
    edges = sorted((min(a, b), max(a, b)) for a, b in g.edges())
    n, m = 40, len(edges)
    masters = [bool(x) for x in rng.random(n) < 0.2]
    fleet = Fleet(e_b=np.full(n, 20.0), e_min=np.full(n, 10.0), e_max=np.full(n, 40.0),
                  p_bn=np.full(n, 80.0), eta_ch=np.full(n, 0.9), eta_dis=np.full(n, 0.9),
                  edges=np.array(edges), sample_ms=1000)  # fmt: skip

    def make() -> Ports:
        return Ports(fleet, edges, masters=masters, has_grid=[bool(x) for x in masters],
                     p_rn_kw=rng.uniform(5, 50, m), horizon=6, before_change=lambda: None)

    state = rng.bit_generator.state
    a = make()
    rng.bit_generator.state = state
    b = make()
    for _ in range(5):
        for i in rng.permutation(n):
            p_r = rng.normal(0, 40, (len(a.of_ger[i]), 6))
            p_r[rng.random(p_r.shape) < 0.1] = -0.0
            p_r[rng.random(p_r.shape) < 0.02] = np.nan
            a.schedule(int(i), p_r.copy())
            _schedule_port_by_port(b, int(i), p_r.copy())
        for x, y in ((a.plan_sched, b.plan_sched), (a.plan_ext, b.plan_ext)):
            np.testing.assert_array_equal(x.view(np.int64), y.view(np.int64))
    assert np.isnan(a.plan_sched).any() and (np.signbit(a.plan_sched) & (a.plan_sched == 0)).any()
