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
import sys
import tempfile
import types
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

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


def njit(**kwargs):  # type: ignore[no-untyped-def]
    """numba.njit, without ``cache`` when configure_cache found no place for one, and one
    specialisation per argument types: a constant argument in a kernel's call to another
    (``_f_row(FP, 0, ...)``) compiles the callee for its plain type, not once more for the
    literal (numba's default), which cost the first run about 3 s of compiling. Kernels
    inlined into their callers (``inline="always"``) are typed in place and left alone."""
    if CACHE_MODE == "none":
        kwargs.pop("cache", None)

    def decorate(func):  # type: ignore[no-untyped-def]
        d = numba.njit(**kwargs)(func)
        if kwargs.get("inline") != "always":
            _plain_types(d)
        return d

    return decorate


class InlineInto:
    """An ``inline=`` cost model for :func:`njit`: the kernel's IR is inlined into the named
    callers only; every other caller calls it compiled once. (Inlining types and lowers the
    kernel again in each caller; a caller whose numbers depend on the inlining, as
    footprint_values' do on _f_row's through loop-invariant hoisting under fastmath, keeps
    it, so that its results stay bitwise those of the inlined code.)"""

    def __init__(self, *callers: str) -> None:
        self.callers = frozenset(callers)

    def __call__(self, expr: Any, caller_ir: Any, callee_ir: Any) -> bool:
        return caller_ir.func_id.func_name in self.callers

    def __repr__(self) -> str:
        return f"InlineInto({', '.join(sorted(self.callers))})"


def _plain_types(d: Any) -> None:
    """Make the dispatcher ``d`` compile every signature for the argument types without
    their literal values (numba.core.types.unliteral)."""
    from numba.core import types as nbtypes

    compile_sig = d.compile

    def compile(sig):  # type: ignore[no-untyped-def]
        if isinstance(sig, tuple):
            sig = tuple(nbtypes.unliteral(t) for t in sig)
        return compile_sig(sig)

    d.compile = compile


configure_cache()


def max_threads() -> int:
    """Threads numba may use in this process (NUMBA_NUM_THREADS; the cores by default)."""
    return int(numba.config.NUMBA_NUM_THREADS)


# -- compiling ahead: the first run's kernels, compiled in parallel processes --------------

#: CPU seconds the planner's kernels take to compile once on one idle core, and the share of
#: that work in compile_ahead's larger part (advance with the block kernels it calls: its
#: process ends last); measured on the 2-core reference machine by
#: ``python bench/first_run.py --compile``
COMPILE_SECONDS = 37.0
LARGEST_SHARE = 0.6


def compile_estimate(processes: int) -> float:
    """The wall seconds compile_ahead(processes) should take here: the largest share of
    COMPILE_SECONDS (all of it in one process), slowed by what else runs (the load
    average), to 5 s."""
    cores = os.cpu_count() or 1
    try:
        busy = os.getloadavg()[0]
    except (AttributeError, OSError):
        busy = 0.0
    share = max(1, min(processes, cores))
    slow = max(1.0, (busy + share) / cores)
    part = 1.0 if share == 1 else max(LARGEST_SHARE, 1.0 / share)
    return max(5.0, 5.0 * round(COMPILE_SECONDS * part * slow / 5.0))


def _dispatchers(module: object) -> dict[str, Any]:
    from numba.core.registry import CPUDispatcher

    return {n: d for n, d in vars(module).items() if isinstance(d, CPUDispatcher)}


def cache_is_warm(module: object, names: Iterable[str] | None = None) -> bool:
    """Whether the cached kernels ``names`` of ``module`` (default: all) have a current entry
    in numba's cache (an index whose source stamp matches: a fresh install, an emptied cache
    or an edited module has none). Reads the index files only; compiles and loads nothing."""
    if CACHE_MODE == "none":
        return False
    found = _dispatchers(module)
    for d in (found.values() if names is None else [found[n] for n in names]):
        cache = getattr(d, "_cache", None)
        cache_file = getattr(cache, "_cache_file", None)
        if cache_file is None:  # a kernel without cache=True
            continue
        try:
            if not cache_file._load_index():
                return False
        except Exception:  # an unreadable index: numba recompiles, as do we
            return False
    return True


def _closure(ds: dict[str, Any], name: str) -> set[str]:
    """``name`` and every kernel it calls, transitively."""
    seen, todo = set(), [name]
    while todo:
        n = todo.pop()
        if n in seen or n not in ds:
            continue
        seen.add(n)
        todo.extend(ds[n].py_func.__code__.co_names)
    return seen


def root_kernels(module: object) -> list[str]:
    """The kernels of ``module`` that no other kernel calls (the ones Python calls): the
    units of work compile_ahead shares between processes."""
    ds = _dispatchers(module)
    called = {name for d in ds.values() for name in d.py_func.__code__.co_names}
    return sorted(n for n in ds if n not in called)


def shares(module: object, count: int) -> list[list[str]]:
    """The root kernels of ``module`` dealt into ``count`` shares of about equal compile
    work. The work of a root: the bytecode of it and of every kernel it calls (inlined or
    not: each compiles in the process that first needs it), less what its share already
    compiles; the costliest root first, each to the share it leaves least loaded. Within a
    share, the roots that need a kernel another share compiles come last (see waits)."""
    ds = _dispatchers(module)
    size = {n: len(d.py_func.__code__.co_code) for n, d in ds.items()}
    closure = {n: _closure(ds, n) for n in root_kernels(module)}
    out: list[list[str]] = [[] for _ in range(count)]
    held: list[set[str]] = [set() for _ in range(count)]
    load = [0] * count
    for name in sorted(closure, key=lambda n: (-sum(size[c] for c in closure[n]), n)):
        add = [sum(size[c] for c in closure[name] - held[k]) for k in range(count)]
        k = min(range(count), key=lambda k: (load[k] + add[k], k))
        out[k].append(name)
        held[k] |= closure[name]
        load[k] += add[k]
    for k, names in enumerate(out):
        names.sort(key=lambda n: bool(waits(module, out, k, n)))
    return out


def waits(module: object, dealt: list[list[str]], index: int, name: str) -> set[str]:
    """The kernels that root ``name`` of share ``index`` calls and a share before it also
    compiles (not inlined: a kernel inlined into its callers is typed in each, not compiled
    on its own): _compile_share compiles ``name`` once those are in the cache, so that they
    are compiled once, not in two processes at the same time (agent_sum calls _eval_block,
    which advance, in share 0, compiles with the three footprints' block kernels)."""
    ds = _dispatchers(module)
    alone = {n for n, d in ds.items() if d.targetoptions.get("inline") != "always"}
    before = set().union(*(_closure(ds, r) for j in range(index) for r in dealt[j]))
    return _closure(ds, name) & before & alone


def _python_kernels(module: object, compiled: set[str]) -> types.ModuleType:
    """A stand-in for ``module``: the kernels in ``compiled`` as they are (they compile on
    their first call and go to the cache), every other one as plain Python (which runs the
    tiny warm-up in a fraction of a second and compiles nothing)."""
    g = dict(vars(module))
    for name, d in _dispatchers(module).items():
        f = d.py_func
        g[name] = types.FunctionType(f.__code__, g, f.__name__, f.__defaults__, f.__closure__)
    proxy = types.ModuleType(f"{module.__name__}-python")  # type: ignore[attr-defined]
    proxy.__dict__.update(g)
    for name in compiled:
        setattr(proxy, name, getattr(module, name))
    return proxy


def _compile_share(index: int, count: int, timeout: float = 120.0) -> None:
    """A compile_ahead process: the planner's warm-up with only share ``index`` of
    ``count`` of the root kernels compiled (and cached), in two rounds: first the roots that
    need nothing an earlier share compiles, then, once that is in the cache (or after
    ``timeout`` s), the others. The parent stops it by closing stdin."""
    import threading
    import time

    from covplan.plan import kernels, planner

    def watch() -> None:  # the parent gone (Ctrl-C, killed): stop at once
        sys.stdin.read()
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
    dealt = shares(kernels, count)
    mine = dealt[index]
    need = {n: waits(kernels, dealt, index, n) for n in mine}
    first = {n for n in mine if not need[n]}
    if first:
        planner.kernels = _python_kernels(kernels, first)  # type: ignore[attr-defined]
        planner.warm_up()
    later = set().union(*need.values())
    if later:
        t_end = time.monotonic() + (timeout if CACHE_MODE != "none" else 0.0)
        while not cache_is_warm(kernels, sorted(later)) and time.monotonic() < t_end:
            time.sleep(0.2)
        planner.kernels = _python_kernels(kernels, set(mine))  # type: ignore[attr-defined]
        planner.warm_up()


def compile_ahead(processes: int) -> None:
    """Compile the planner's kernels into numba's cache in ``processes`` processes at once,
    each a share of the root kernels (numba compiles one function at a time per process, so
    this is the only way to use more than one core for it). Returns when all have ended;
    a process that fails only leaves its kernels to compile on first use."""
    import subprocess

    code = "import sys; from covplan.plan._numba import _compile_share; " \
           "_compile_share(int(sys.argv[1]), int(sys.argv[2]))"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(k), str(processes)],
                              stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
             for k in range(processes)]
    try:
        for p in procs:
            p.wait()
    finally:
        for p in procs:
            if p.stdin is not None:
                p.stdin.close()
            if p.poll() is None:
                p.kill()
                p.wait()
