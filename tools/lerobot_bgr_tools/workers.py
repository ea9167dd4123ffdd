"""Worker pools whose processes die with their parent.

The benchmark, the ablation scripts and ``collect`` run episodes in spawned processes (robosuite's GL contexts
and torch do not survive ``fork``). ``ProcessPoolExecutor`` stops its workers on a clean exit or Ctrl-C, but when
the parent is killed (``kill``, a job scheduler's SIGTERM, an out-of-memory kill) the workers are left running and
keep the cores busy. On Linux each worker therefore asks the kernel for SIGTERM when its parent dies
(``prctl(PR_SET_PDEATHSIG)``); elsewhere the pool behaves as the standard library's.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


def die_with_parent(parent_pid: int) -> bool:
    """Ask for SIGTERM when the process that started this one exits. Returns whether the request was made.

    ``parent_pid`` guards the race the man page warns about: a parent that died before the request was made
    (this process was already re-parented) is detected, and this process exits at once."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        return False
    if os.getppid() != parent_pid:
        os._exit(1)
    return True


def _start_worker(parent_pid: int, initializer: Callable | None, initargs: tuple) -> None:
    die_with_parent(parent_pid)
    if initializer is not None:
        initializer(*initargs)


def spawn_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes that exit when this process does.

    ``initializer(*initargs)`` runs in each worker after the parent-death request, as in the standard library."""
    return ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), initializer, initargs),
    )
