"""The paper's section-3 control math, as a library of pure functions and frozen dataclasses.

No SimPy, Mesa or rerun import lives here.  Find an equation by its number:

=========  ==============================================  ==========================
Equation   What                                            Where
=========  ==============================================  ==========================
(2)-(10)   MMPC problem, objective, J, energy recursion    :mod:`.mmpc`
(2)-(10)   exact: Clarabel QP + branch and bound (proven)  :mod:`.exact`
(2)-(10)   exact: closed forms, proven by their duals      :mod:`.lagrange`
(2)-(10)   pymoo GA, feasible by construction              :mod:`.ga`
(2)-(10)   a GER's problem built from its data (and key)   :mod:`.source`
(11)-(15)  shift to ME_ref, UC                             :mod:`.shift`
(16)-(17)  dE_ref, m_a; Tables 1-2; Fig. 11                :mod:`.fuzzy`
(18)       clip of NP_c to P_c                             :mod:`.compensation`
(19)-(22)  fast compensation strategy (FCS)                :mod:`.compensation`
section 3.2.1  forecast-error models                       :mod:`.forecast`
=========  ==============================================  ==========================
"""

from ger_abm.control.compensation import (
    FcsResult,
    check_adjacency,
    clip_compensation,
    compensation_balance,
    edge_compensation_balance,
    fast_compensation,
    fcs_accept,
    fcs_offers,
)
from ger_abm.control.forecast import BetaPvError, GaussianError, UErrorModel
from ger_abm.control.fuzzy import FuzzyTracker, delta_e_ref, emergency_factor
from ger_abm.control.mmpc import (
    MmpcProblem,
    MmpcResult,
    band_violation,
    energy_trajectory,
    nominal_plan,
    port_band,
    shifted_plan,
    solve_mmpc,
    u_layer_power,
)
from ger_abm.control.shift import ShiftResult, buffer_shift, uncomfortable_index

__all__ = [
    "BetaPvError",
    "FcsResult",
    "FuzzyTracker",
    "GaussianError",
    "MmpcProblem",
    "MmpcResult",
    "ShiftResult",
    "UErrorModel",
    "band_violation",
    "buffer_shift",
    "check_adjacency",
    "clip_compensation",
    "compensation_balance",
    "delta_e_ref",
    "edge_compensation_balance",
    "emergency_factor",
    "energy_trajectory",
    "fast_compensation",
    "fcs_accept",
    "fcs_offers",
    "nominal_plan",
    "port_band",
    "shifted_plan",
    "solve_mmpc",
    "u_layer_power",
    "uncomfortable_index",
]
