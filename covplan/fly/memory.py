"""The flying process's memory: no kernel thread holds its memory map while it flies.

Shared by both ends of the link, the flight (covplan.fly.fly) and the built-in fleet
(covplan.fly.sim), which may run in one process (tests, `covplan sim` beside a flight).
"""

from __future__ import annotations

import contextlib
import ctypes
import sys
import threading
from collections.abc import Iterator

PR_SET_THP_DISABLE = 41  # linux/prctl.h
PR_GET_THP_DISABLE = 42
_thp_lock = threading.Lock()
_thp_users = 0
_thp_before = 0


def _prctl(option: int, arg: int = 0) -> int:
    """prctl(2) through libc; -1 where there is none (not Linux, or a kernel without it)."""
    if not sys.platform.startswith("linux"):
        return -1
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(ctypes.c_int(option), ctypes.c_ulong(arg), ctypes.c_ulong(0),
                              ctypes.c_ulong(0), ctypes.c_ulong(0)))
    except (OSError, AttributeError):
        return -1


@contextlib.contextmanager
def unscanned_memory() -> Iterator[None]:
    """No kernel thread holds this process's memory map while it flies: transparent huge
    pages are off for the process (prctl PR_SET_THP_DISABLE, inherited by the processes it
    starts) from the first flight or simulated fleet of the process to the last one's end,
    then as they were.

    numpy asks for huge pages (madvise MADV_HUGEPAGE) for every array of 4 MB or more, which
    puts the whole process on khugepaged's list even where the system's setting is
    ``madvise``. khugepaged scans a process with the process's memory-map lock held and runs
    at nice 19: beside CPU-bound processes it gets a few milliseconds every second or so, and
    holds the lock for as long. Any thread of ours that then maps, unmaps or protects memory
    (glibc growing a thread's malloc arena calls mprotect) waits in the kernel, in state D,
    with the interpreter lock held, and every thread of the process with it: stalls of 14 to
    99.6 s in the reconfiguration tests beside two busy processes, caught by /proc (a thread
    in ``do_mprotect_pkey`` holding the GIL; an exiting process in ``__khugepaged_exit``,
    18 s). With the flag set, khugepaged drops the process at its next visit without waiting
    for the lock. A flight needs no huge pages: its arrays are small."""
    global _thp_users, _thp_before
    with _thp_lock:
        if _thp_users == 0:
            _thp_before = _prctl(PR_GET_THP_DISABLE)
            if _thp_before == 0:
                _prctl(PR_SET_THP_DISABLE, 1)
        _thp_users += 1
    try:
        yield
    finally:
        with _thp_lock:
            _thp_users -= 1
            if _thp_users == 0 and _thp_before == 0:
                _prctl(PR_SET_THP_DISABLE, 0)


def huge_pages_off() -> bool:
    """Transparent huge pages are off for this process (PR_GET_THP_DISABLE)."""
    return _prctl(PR_GET_THP_DISABLE) == 1
