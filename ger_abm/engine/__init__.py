"""The engine: SimPy kernel on an integer-ms clock, Mesa agents on the graph, messages.

Import order (one way): ``control`` <- ``engine.kernel``/``network``/``fleet``/``protocol``
<- ``engine.model``.
"""

from ger_abm.engine.kernel import MMPC_PERIOD_MS, TRACKING_PERIOD_MS, Kernel, Priority
from ger_abm.engine.model import GerAgent, GridModel, SimulationResult, simulate
from ger_abm.engine.network import LinkSpec, Message, MessageNetwork
from ger_abm.engine.protocol import (
    FcsTimings,
    FlcTracking,
    NoSharing,
    SharingProtocol,
    TrackingInputs,
)
from ger_abm.engine.spec import EdgeSpec, GerSpec, GridPortSpec, NetworkScenario

__all__ = [
    "MMPC_PERIOD_MS",
    "TRACKING_PERIOD_MS",
    "EdgeSpec",
    "FcsTimings",
    "FlcTracking",
    "GerAgent",
    "GerSpec",
    "GridModel",
    "GridPortSpec",
    "Kernel",
    "LinkSpec",
    "Message",
    "MessageNetwork",
    "NetworkScenario",
    "NoSharing",
    "Priority",
    "SharingProtocol",
    "SimulationResult",
    "TrackingInputs",
    "simulate",
]
