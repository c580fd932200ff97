"""The cyclic garbage collector while the engine runs: a model's run
(:meth:`ger_abm.engine.model.GridModel.run`) and the solve worker (``_solve_worker``).

What was built before (agents, specs, solvers, arrays, the worker's imports: long-lived)
is moved out of the collector's sight (``gc.freeze``), so that its passes scan only what
comes after (1,000 GERs x 1 h: full collections 1.39 -> 0.30 s).  And a run makes no
cyclic garbage (measured with the collector off: a 1,000-GER run of 3 h, with and
without the solve worker, the ten-GER day, its device-level day, the faults day and the
LTE feeder leave no unreachable object): what it allocates is freed by reference
counting, so the passes find nothing.  At CPython 3.11's threshold of 700 (the default) they
ran thousands of times an hour, set off by each tick's burst of messages, events and
problems (a 10,000-GER hour: 6,199 passes, 46 of them full, 10.5 s of a 57.6 s run).  So
the young generation's threshold is raised to :data:`YOUNG_THRESHOLD` meanwhile, and
the run collects its young generation itself at every 3-min boundary
(:func:`young_pass`): cyclic garbage a user's protocol or policy makes is collected
within the interval it was made in, whatever the threshold.  The older generations'
thresholds are kept (they count the young generation's passes, so they pass once every
ten boundaries, and once every hundred).  A collector turned off (``gc.disable()``, or a
threshold of 0) stays off.  Nothing of a run's results depends on the collector unless a
user's code runs finalizers (``__del__``, weakref callbacks) whose order matters: the
engine has none, and a test compares a run at Python's threshold with one at this one,
bit for bit.

Runs that overlap (in threads, or a run inside another's callback) share one set-up:
the first to begin makes it, the last to end undoes it.  Objects frozen before the first
began stay frozen after the last (the model's too, then).
"""

from __future__ import annotations

import gc
import threading

#: The young generation's threshold while the engine runs (CPython 3.11's default: 700).
YOUNG_THRESHOLD = 1_000_000

_lock = threading.Lock()
_depth = 0
_saved: tuple[int, ...] = (700, 10, 10)
_unfreeze = True  # whether the last to end unfreezes (nothing was frozen before)


class QuietCollector:
    """The collector as the module's docstring says, from :meth:`enter` until
    :meth:`restore`."""

    def __init__(self) -> None:
        self._entered = False
        #: the thresholds before the first of the overlapping runs began
        self.threshold: tuple[int, ...] = gc.get_threshold()

    def enter(self) -> QuietCollector:
        global _depth, _saved, _unfreeze
        with _lock:
            if self._entered:
                return self
            self._entered = True
            _depth += 1
            if _depth == 1:
                _saved = gc.get_threshold()
                _unfreeze = gc.get_freeze_count() == 0
            self.threshold = _saved
        gc.collect()
        gc.freeze()
        with _lock:
            if _saved[0] != 0 and gc.get_threshold() == _saved:
                gc.set_threshold(max(_saved[0], YOUNG_THRESHOLD), *_saved[1:])
        return self

    def restore(self) -> None:
        """The thresholds as they were, and what was frozen back in the collector's sight,
        once every overlapping run has ended (a second call does nothing)."""
        global _depth
        with _lock:
            if not self._entered:
                return
            self._entered = False
            _depth -= 1
            if _depth:
                return
            gc.set_threshold(*_saved)
            if _unfreeze:
                gc.unfreeze()


def young_pass() -> None:
    """A pass over the young generation (what a run allocated since the last one and
    still holds), unless the collector is turned off."""
    if gc.isenabled() and gc.get_threshold()[0] != 0:
        gc.collect(0)
