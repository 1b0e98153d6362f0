"""The worker plugin of a sweep's cluster (imports distributed, so only loaded with it)."""

from __future__ import annotations

import signal
import threading
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin


class WorkerSetup(WorkerPlugin):
    """A sweep's worker process. It ignores SIGINT: Ctrl-C in a terminal reaches every
    process of its group, and only the client should act on it (keeping every finished
    case). (Its cases run their DDP on ``runner.WORKER_THREADS``, passed with each case.)"""

    idempotent = True

    def setup(self, worker: Any) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
