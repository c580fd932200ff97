"""What the sweep installs in its LocalCluster's worker processes."""

from __future__ import annotations

import signal
import threading
from typing import Any

from distributed import WorkerPlugin


class IgnoreSigint(WorkerPlugin):
    """The worker process ignores SIGINT.  Ctrl-C, which a terminal sends to the whole
    process group, then reaches the sweep alone: it stops submitting, keeps the finished
    rows and cancels the runs in progress, instead of interrupting them into spurious
    failures.  A plugin is set up on every worker, those the nanny restarts too."""

    name = "ger-abm-ignore-sigint"

    def setup(self, worker: Any) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
