"""The worker plugin of a sweep's cluster (imports distributed, so only loaded with it)."""

from __future__ import annotations

import signal
import threading
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin


class WorkerSetup(WorkerPlugin):
    """A sweep's worker process. It ignores SIGINT: Ctrl-C in a terminal reaches every
    process of its group, and only the client should act on it (keeping every finished
    case). Its DDP solves run on one thread (``ddp.MAX_THREADS``) whatever a case's
    solver.ddp.threads: the sweep runs one single-threaded worker per core, so a second
    thread would only compete with the other worker (the same numbers on any count)."""

    idempotent = True

    def setup(self, worker: Any) -> None:
        from kbplan.solvers import ddp

        ddp.MAX_THREADS = 1
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
