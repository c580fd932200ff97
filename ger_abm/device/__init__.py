"""Section 2 of the paper: the five-layer GER at the converter level.

* :mod:`.spec` -- the layers as data: :class:`NodeSpec` (bus and ports),
  :class:`ConverterSpec` (C1-C6: layer, mode, rating, time constant), :class:`BufferSpec`
  (B-layer buffers, in parallel if several), :class:`GerDeviceSpec`, :func:`paper_ger`.
* :mod:`.model` -- :class:`DeviceModel`: one GER's averaged converters and DC bus (1), exact
  1 ms integration, faults and the Fig. 4 fallback routes.
* :mod:`.fleet` -- :class:`DeviceFleet`: the same physics batched across a network's GERs.
"""

from ger_abm.device.fleet import DeviceFleet, DeviceParams
from ger_abm.device.model import DeviceModel
from ger_abm.device.spec import BufferSpec, ConverterSpec, GerDeviceSpec, NodeSpec, paper_ger

__all__ = [
    "BufferSpec",
    "ConverterSpec",
    "DeviceFleet",
    "DeviceModel",
    "DeviceParams",
    "GerDeviceSpec",
    "NodeSpec",
    "paper_ger",
]
