"""ger-abm: a discrete-event, agent-based simulator of grid energy routers (GERs).

After Chen, Xia, Chen, "Hierarchical Structure Design and Primary Energy Dispatching
Strategy of Grid Energy Router".  Layers import one way:

* :mod:`ger_abm.control` -- the paper's section-3 math (pure numpy/scipy, plus pymoo,
  Clarabel and scikit-fuzzy as solvers and reference); no SimPy, Mesa or rerun.
* the device-physics layer, the engine (SimPy and Mesa), I/O, then the CLI.
"""

from ger_abm import _native

_native.check()  # before any engine module: the compiled build runs only where it is current

from ger_abm.errors import ConfigError, GerAbmError, SolverError  # noqa: E402

__version__ = "0.1.0"

__all__ = ["ConfigError", "GerAbmError", "SolverError", "__version__"]
