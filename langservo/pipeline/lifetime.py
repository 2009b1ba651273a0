"""Worker processes that end with their parent, and SIGTERM handled like Ctrl-C.

A suite worker left running after its parent died would go on appending to a share's log, beside a
restarted run on the same files. On Linux the kernel kills the worker when its parent dies
(PR_SET_PDEATHSIG, SIGKILL included); elsewhere a thread watches the parent's PID.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import threading
import time
from typing import Any

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _set_pdeathsig(sig: int) -> bool:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, every_s: float = 0.5) -> None:
    while os.getppid() == parent_pid:
        time.sleep(every_s)
    os._exit(1)


def die_with_parent(parent_pid: int) -> None:
    """Make this process end when `parent_pid` (its parent) does; the worker initializer of a pool."""
    if not _set_pdeathsig(signal.SIGKILL):
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="watch-parent").start()
    if os.getppid() != parent_pid:  # the parent died before the death signal was set
        os._exit(1)


def worker_init(parent_pid: int) -> None:
    """A suite worker's first step: die with the parent; leave Ctrl-C to the parent, which stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be. A subclass, because CPython ends a
    process with SIGINT at exit when a plain KeyboardInterrupt passed through exec'd code (a dataclass
    being defined, say) even if it was caught later; its exact-type check does not match a subclass,
    so the caught interrupt exits with the code the command returns."""


def sigterm_as_interrupt() -> Any:
    """Raise `Terminated` (a KeyboardInterrupt) on SIGTERM, so `kill` stops a run as Ctrl-C does
    (cleanly, its workers stopped); returns the previous handler."""
    def handler(signum: int, frame: Any) -> None:
        raise Terminated(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)
