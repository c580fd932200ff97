"""What one GER's MMPC problem (2)-(10) is built from, and the building.

A GER's problem at a 15-min tick is its constant data (its ports' dispatch profiles,
alpha and ratings, its U-layer's forecast variation, its buffer's bounds, rating and
efficiencies: a :class:`ProblemSource`) read over the tick's slots, with what changes
from tick to tick: the energy it measured, the plans its masters sent (a slave's given
ports) and the limits of its converters under a fault.  :meth:`ProblemSource.problem`
builds it, the one builder of the engine's agents (:meth:`GerAgent.mmpc_problem
<ger_abm.engine.model.GerAgent.mmpc_problem>`) and of the solve worker
(:mod:`ger_abm._solve_worker`), which is handed a source once and then, per problem,
only what changes (:func:`problem_key`): the two build the same problem, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ger_abm.control._checks import FloatArray
from ger_abm.control.problem import MmpcProblem

#: A problem's identity beside its source (:func:`problem_key`): the slots' bytes, the
#: energy's bits, the given ports' ``(edge, bytes)`` by edge, the converters' limits
#: ``(port, kW)`` by port, the buffer's limit.
ProblemKey = tuple[bytes, str, tuple[tuple[int, bytes], ...], tuple[tuple[int, float], ...],
                   float | None]  # fmt: skip


def problem_key(slots: np.ndarray, e_now_kwh: float, from_masters: dict[int, np.ndarray],
                port_limits: dict[int, float], p_bn_limit: float | None) -> ProblemKey:  # fmt: skip
    """What tells two of one source's problems apart: equal keys, the same problem to the
    last bit (``e_now_kwh`` by its bits: 0.0 is not -0.0; the slots by their int64 bytes
    and the given ports by their float64 bytes, what :meth:`ProblemSource.problem` reads
    of them, and what :meth:`ProblemSource.problem_of` reads back)."""
    return (np.ascontiguousarray(slots, dtype=np.int64).tobytes(), float(e_now_kwh).hex(),
            tuple((e, np.ascontiguousarray(a, dtype=np.float64).tobytes())
                  for e, a in sorted(from_masters.items())),
            tuple(sorted(port_limits.items())), p_bn_limit)  # fmt: skip


def _cyc(profile: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """A cyclic per-slot profile over ``slots``."""
    return np.asarray(profile, dtype=float)[slots % np.size(profile)]


@dataclass(frozen=True, eq=False)
class ProblemSource:
    """One GER's constant MMPC data, as its validated scenario gives them.

    Attributes:
        role: ``"master"`` or ``"slave"``.
        port_keys: (Ns,) each R-port's key: its edge's index, -1 for the grid port (the
            keys of a fault's ``port_limits`` and of a slave's given ports).
        edge_ports: (Ns,) whether each port is an edge's (only those are given).
        stacked: (Ns, L) kW, the ports' dispatch profiles signed into the GER when they
            share one length L (read-only), else None.
        profiles: each port's profile (L_i,) kW where they do not (else empty: the
            source crosses the pipe once per agent, and the stacked table is the same).
        alpha: (Ns,) each port's alpha (read-only).
        p_rn: (Ns,) kW, each port's rating as specified (read-only).
        p_u_var: (L_u,) kW, the U-layer's forecast variation profile.
        e_min, e_max: kWh; p_bn: kW; eta_ch, eta_dis; dt_h: h.
        min_rating: kW, the least rating a fault leaves a converter.
    """

    role: str
    port_keys: tuple[int, ...]
    edge_ports: tuple[bool, ...]
    stacked: FloatArray | None
    profiles: tuple[FloatArray, ...]
    alpha: FloatArray
    p_rn: FloatArray
    p_u_var: FloatArray
    e_min: float
    e_max: float
    p_bn: float
    eta_ch: float
    eta_dis: float
    dt_h: float
    min_rating: float

    def port_data(self, slots: np.ndarray, port_limits: dict[int, float]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Its ports' dispatch P_ref over ``slots`` (Ns, len(slots)) kW into the GER, alpha
        (Ns,) and ratings (Ns,) kW (a converter's fault limits its port's:
        ``port_limits``).  The P_ref is a new array; alpha and the ratings without a
        fault are shared and read-only."""
        if self.stacked is not None:
            refs = self.stacked[:, slots % self.stacked.shape[1]]
        else:
            refs = np.array([_cyc(p, slots) for p in self.profiles])
        rns = self.p_rn
        if port_limits:  # its converters' faults
            rns = rns.copy()
            for row, k in enumerate(self.port_keys):
                if k in port_limits:
                    rns[row] = max(min(rns[row], port_limits[k]), self.min_rating)
        return refs, self.alpha, rns

    def problem(self, slots: np.ndarray, e_now_kwh: float, from_masters: dict[int, np.ndarray],
                port_limits: dict[int, float], p_bn_limit: float | None
                ) -> MmpcProblem:  # fmt: skip
        """The problem (2)-(10) over ``slots`` from the energy ``e_now_kwh``;
        ``from_masters`` maps an edge to the power its master's plan puts into this GER
        (a slave's given ports; the others carry their reference within the port's
        rating); ``port_limits`` and ``p_bn_limit`` (None: as specified) its converters'
        fault limits.  Built by :meth:`MmpcProblem.prechecked`: everything but
        ``e_init`` and the given ports comes from the checked scenario."""
        p_ref, alpha, p_rn = self.port_data(slots, port_limits)
        given = None
        if self.role == "slave":
            given = np.clip(p_ref, -p_rn[:, None], p_rn[:, None])
            for row, k in enumerate(self.port_keys):
                if self.edge_ports[row] and k in from_masters:
                    given[row] = from_masters[k]
            alpha = np.maximum(alpha, 0.0)
        return MmpcProblem.prechecked(
            p_ref=p_ref, alpha=alpha, p_rn=p_rn, p_u_var=_cyc(self.p_u_var, slots),
            e_init=e_now_kwh, e_min=self.e_min, e_max=self.e_max,
            p_bn=self.p_bn if p_bn_limit is None else max(p_bn_limit, self.min_rating),
            eta_ch=self.eta_ch, eta_dis=self.eta_dis, dt_h=self.dt_h, role=self.role,
            p_r_given=given,
        )  # fmt: skip

    def problem_of(self, key: ProblemKey) -> MmpcProblem:
        """:meth:`problem` of the problem whose :func:`problem_key` is ``key`` (its slots'
        bytes hold their int64 numbers): the same problem, bit for bit."""
        given = {e: np.frombuffer(b, dtype=np.float64) for e, b in key[2]}
        return self.problem(np.frombuffer(key[0], dtype=np.int64), float.fromhex(key[1]),
                            given, dict(key[3]), key[4])  # fmt: skip
