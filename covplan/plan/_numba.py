"""numba, configured once: the threading layer is chosen before any parallel kernel runs, and
the compiled-kernel cache gets a place it can write.

The TBB layer warns on the older TBB some images ship; OpenMP or numba's own workqueue
behave the same for covplan's kernels.

The cache (``cache=True`` kernels): numba keeps it in ``__pycache__`` beside covplan's
modules, else in the user's cache folder (``~/.cache/numba``); when neither is writable (a
read-only install and a HOME that is not writable) it raises "cannot cache function ...: no
locator available" as the first kernel is defined. :func:`configure_cache` then points numba
at a private folder of the user's in the temporary directory (``NUMBA_CACHE_DIR``, so worker
processes use it too), or, failing that, compiles without a cache (one warning).
"""

from __future__ import annotations

import os
import stat
import tempfile
import warnings
from collections.abc import Iterable
from pathlib import Path

import numba

numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

prange = numba.prange
set_num_threads = numba.set_num_threads
get_num_threads = numba.get_num_threads

#: set by configure_cache: "default" (numba's own places), "fallback" (CACHE_DIR set by
#: covplan) or "none" (kernels compiled in every process)
CACHE_MODE = "default"


class NoCacheWarning(UserWarning):
    """No writable place for numba's compiled-kernel cache: kernels compile in each run."""


def _writable(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` exists or can be made, and a file can be made in it (numba's own
    test for a cache folder)."""
    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _private_dir(folder: Path) -> bool:
    """``folder`` made (mode 0700) or found as a real folder of this user that nobody else
    can write: a cache is loaded as code, so a folder another user could fill is refused."""
    try:
        os.makedirs(folder, mode=0o700, exist_ok=True)
        st = os.lstat(folder)
    except OSError:
        return False
    getuid = getattr(os, "getuid", None)
    if not stat.S_ISDIR(st.st_mode) or (getuid is not None and st.st_uid != getuid()):
        return False
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return False
    return _writable(folder)


def _module_dirs() -> list[Path]:
    """The folders of covplan's modules (where numba's in-tree cache would go)."""
    root = Path(__file__).resolve().parents[1]
    return sorted({p.parent for p in root.rglob("*.py")})


def _user_cache_dir() -> str:
    from numba.misc.appdirs import AppDirs

    return str(AppDirs(appname="numba", appauthor=False).user_cache_dir)


def fallback_cache_dir() -> Path:
    """The private fallback: ``<tmp>/covplan-numba-<uid>``."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"covplan-numba-{uid}"


def configure_cache(module_dirs: Iterable[Path] | None = None, user_dir: str | None = None,
                    fallback: Path | None = None) -> str:
    """Make sure every cached kernel has a writable cache: numba's own places when they are
    writable (NUMBA_CACHE_DIR when the user set one), else ``fallback`` (see
    fallback_cache_dir), else none. Returns and records the mode (CACHE_MODE)."""
    global CACHE_MODE
    given = numba.config.CACHE_DIR
    if given and _writable(given):
        CACHE_MODE = "default"
        return CACHE_MODE
    dirs = list(_module_dirs() if module_dirs is None else module_dirs)
    in_tree = all(_writable(d / "__pycache__") for d in dirs)
    if not given and (in_tree or _writable(user_dir or _user_cache_dir())):
        CACHE_MODE = "default"
        return CACHE_MODE
    place = fallback or fallback_cache_dir()
    if _private_dir(place):
        numba.config.CACHE_DIR = str(place)
        os.environ["NUMBA_CACHE_DIR"] = str(place)  # for worker processes
        CACHE_MODE = "fallback"
        return CACHE_MODE
    CACHE_MODE = "none"
    where = f"NUMBA_CACHE_DIR {given}" if given else "covplan's install folder, ~/.cache"
    warnings.warn(f"no writable place for compiled kernels ({where} and {place} are not "
                  "writable): each run compiles them again (set NUMBA_CACHE_DIR to a "
                  "writable folder)", NoCacheWarning, stacklevel=2)
    return CACHE_MODE


def njit(*args, **kwargs):  # type: ignore[no-untyped-def]
    """numba.njit, without ``cache`` when configure_cache found no place for one."""
    if CACHE_MODE == "none":
        kwargs.pop("cache", None)
    return numba.njit(*args, **kwargs)


configure_cache()


def max_threads() -> int:
    """Threads numba may use in this process (NUMBA_NUM_THREADS; the cores by default)."""
    return int(numba.config.NUMBA_NUM_THREADS)
