"""Inputs that are not files, and disks that fail (issue 26, part 6), through the CLI: a FIFO
or a link to /dev/zero as a structure or a mission, files beyond their bound, an injected
ENOSPC or EIO in every writing command, a SIGKILL between the swap's two renames (and at the
other points of a swap), and a numba cache with no writable default. Each one line, nothing
lost, nothing hidden left behind."""

from __future__ import annotations

import builtins
import errno
import io
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
from cp_helpers import ROOT
from test_bad_inputs import mission, refused, tree
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.files import LIMITS
from covplan.io.folders import (
    MARKER,
    LeftoverWarning,
    _owner,
    recover_leftovers,
    write_folder,
)

runner = CliRunner()
WT = str(ROOT)


def hidden(folder: Path) -> list[str]:
    """Hidden entries covplan might have left in ``folder`` (its own marker aside)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and p.name != MARKER)


# ============================================================================ not files


class FifoGuard:
    """A FIFO at ``path``; should a reader block on it, a thread opens its other end after
    ``after`` s and closes it, so a regression fails the test instead of hanging it."""

    def __init__(self, path: Path, after: float = 20.0) -> None:
        os.mkfifo(path)
        self.path, self.done = path, threading.Event()
        self.thread = threading.Thread(target=self._unblock, args=(after,), daemon=True)
        self.thread.start()

    def _unblock(self, after: float) -> None:
        if not self.done.wait(after):
            with open(self.path, "wb"):
                pass

    def close(self) -> None:
        self.done.set()
        self.thread.join()


@pytest.mark.parametrize("name,kind", [("fifo.obj", "fifo"), ("zero.obj", "zero"),
                                       ("zero.xyz", "zero"), ("sock.ply", "socket")])
def test_a_structure_that_is_no_regular_file_is_refused_by_name(tmp_path, name, kind):
    path = tmp_path / name
    guard = sock = None
    if kind == "fifo":
        guard = FifoGuard(path)
    elif kind == "zero":
        path.symlink_to("/dev/zero")
    else:
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(path))
    try:
        r = runner.invoke(app, ["extract", str(path), "-o", str(tmp_path / "lm.ply")])
    finally:
        if guard:
            guard.close()
        if sock:
            sock.close()
    want = {"fifo": "is a FIFO (named pipe), not a regular file",
            "zero": "is a character device (a link to /dev/zero), not a regular file",
            "socket": "is a socket, not a regular file"}[kind]
    refused(r, str(path), want, "expected a mesh or point cloud file")
    assert not (tmp_path / "lm.ply").exists() and not hidden(tmp_path)


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_a_mission_that_is_no_regular_file_is_refused_by_name(tmp_path, kind):
    path = tmp_path / "m.yaml"
    guard = FifoGuard(path) if kind == "fifo" else None
    if kind == "zero":
        path.symlink_to("/dev/zero")
    try:
        r = runner.invoke(app, ["plan", str(path), "-o", str(tmp_path / "plan")])
    finally:
        if guard:
            guard.close()
    refused(r, str(path), "FIFO" if kind == "fifo" else "character device",
            "expected a mission file")
    assert not (tmp_path / "plan").exists()


def test_files_beyond_their_bound_are_refused_with_the_bound(tmp_path):
    m = tmp_path / "big.yaml"
    with open(m, "wb") as fh:  # sparse: no disk used
        fh.truncate(LIMITS.mission + 1)
    refused(runner.invoke(app, ["plan", str(m)]), str(m), "is 16 MiB; a mission file may be "
            "at most 16 MiB")
    s = tmp_path / "huge.las"
    with open(s, "wb") as fh:
        fh.truncate(LIMITS.structure + 2**30)
    refused(runner.invoke(app, ["extract", str(s), "-o", str(tmp_path / "lm.ply")]), str(s),
            "is 17 GiB; a mesh or point cloud file may be at most 16 GiB")


# ============================================================================ full disks


class _Full:
    """A file open for writing whose every write fails as a full disk (or an I/O error)."""

    def __init__(self, fh, code: int) -> None:  # type: ignore[no-untyped-def]
        self._fh, self._code = fh, code

    def write(self, data):  # type: ignore[no-untyped-def]
        raise OSError(self._code, os.strerror(self._code))

    def __enter__(self):  # type: ignore[no-untyped-def]
        return self

    def __exit__(self, *exc):  # type: ignore[no-untyped-def]
        self._fh.close()

    def __getattr__(self, name):  # type: ignore[no-untyped-def]
        return getattr(self._fh, name)


def fail_writes_of(monkeypatch, name: str, code: int = errno.ENOSPC) -> None:  # type: ignore[no-untyped-def]
    """From now on, writes to a file called ``name`` (or to a temporary ``.name.*`` of it)
    fail with ``code``, as on a disk that just filled up; nothing else changes."""
    def hit(path) -> bool:  # type: ignore[no-untyped-def]
        base = os.path.basename(os.fsdecode(path)) if isinstance(path, (str, bytes, os.PathLike)) \
            else ""
        return base == name or base.startswith(f".{name}.")

    def wrap(opener):  # type: ignore[no-untyped-def]
        def patched(file, mode="r", *a, **k):  # type: ignore[no-untyped-def]
            fh = opener(file, mode, *a, **k)
            return _Full(fh, code) if any(c in mode for c in "wax") and hit(file) else fh
        return patched

    real_fdopen = os.fdopen

    def fdopen(fd, mode="r", *a, **k):  # type: ignore[no-untyped-def]
        fh = real_fdopen(fd, mode, *a, **k)
        if any(c in mode for c in "wax") and hit(os.readlink(f"/proc/self/fd/{fd}")):
            return _Full(fh, code)
        return fh

    monkeypatch.setattr(io, "open", wrap(io.open))
    monkeypatch.setattr(builtins, "open", wrap(builtins.open))
    monkeypatch.setattr(os, "fdopen", fdopen)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """A plan, its trajectories and their report, made once; tests copy them."""
    d = tmp_path_factory.mktemp("outputs")
    m = mission(d)
    for args in (["plan", str(m), "-o", str(d / "plan")],
                 ["smooth", str(d / "plan"), "-o", str(d / "traj"), "-m", str(m)],
                 ["report", str(d / "plan"), "-m", str(m), "-o", str(d / "report")]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
    return d, m


def _copy(outputs, where: Path) -> tuple[Path, Path]:  # type: ignore[no-untyped-def]
    d, m = outputs
    for name in ("plan", "traj", "report"):
        shutil.copytree(d / name, where / name)
    return where, m


COMMANDS = {
    # command: (argv builder, output name, file whose write fails, code)
    "plan": (lambda w, m: ["plan", str(m), "-o", str(w / "plan")], "plan", "plan.yaml",
             errno.ENOSPC),
    "smooth": (lambda w, m: ["smooth", str(w / "plan"), "-o", str(w / "traj"), "-m", str(m)],
               "traj", "smooth.yaml", errno.ENOSPC),
    "report": (lambda w, m: ["report", str(w / "plan"), "-m", str(m), "-o", str(w / "report")],
               "report", "audit.yaml", errno.EIO),
    "extract": (lambda w, m: ["extract", str(ROOT / "examples" / "sim_cylinder.ply"), "-o",
                              str(w / "plan" / "landmarks.ply"), "--voxel", "0.2"],
                "plan/landmarks.ply", "landmarks.ply", errno.ENOSPC),
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_full_disk_is_one_line_naming_the_path_and_what_was_kept(outputs, tmp_path,
                                                                    monkeypatch, command):
    w, m = _copy(outputs, tmp_path)
    argv, out_name, failing, code = COMMANDS[command]
    before = {n: tree(w / n) for n in ("plan", "traj", "report")}
    fail_writes_of(monkeypatch, failing, code)
    r = runner.invoke(app, argv(w, m))
    monkeypatch.undo()
    why = "no space left on device (ENOSPC)" if code == errno.ENOSPC else \
        "input/output error (EIO)"
    target = w / out_name
    line = refused(r, why, f"{target} is unchanged")
    assert line.startswith(f"error: {target}") and ".new-" not in line  # the path as the
    # user knows it (the file, or the folder it was going into), not a temporary's
    assert {n: tree(w / n) for n in ("plan", "traj", "report")} == before  # nothing lost
    assert not hidden(w) and not hidden(w / "plan")  # nothing hidden left behind
    assert not [p for p in w.iterdir() if ".failed-" in p.name]


def test_a_full_disk_in_run_names_the_file_and_the_kept_partial_run(tmp_path, monkeypatch):
    m = mission(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / MARKER).write_text("kind: run\nformat: 1\n")
    (out / "keep.txt").write_text("the previous run")
    fail_writes_of(monkeypatch, "plan.yaml")
    r = runner.invoke(app, ["run", str(m), "-o", str(out)])
    monkeypatch.undo()
    line = refused(r, f"{out / 'plan'}", "no space left on device (ENOSPC)",
                   f"{out} is unchanged", "out.failed-1")
    assert ".new-" not in line  # the path as the user knows it, not a temporary's
    assert (out / "keep.txt").read_text() == "the previous run"
    assert (tmp_path / "out.failed-1" / "landmarks.ply").exists()
    assert not hidden(tmp_path)


# ============================================================================ interrupted swaps

_KILL = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    sys.path.insert(0, {wt!r})
    from covplan.io import folders
    target, when = Path(sys.argv[1]), sys.argv[2]
    real = os.replace
    def replace(src, dst):
        src, dst = Path(src), Path(dst)
        if when == "between" and dst == target.resolve() and ".new-" in src.name:
            os.kill(os.getpid(), signal.SIGKILL)  # after the first rename, before the second
        if when == "content" and dst.parent == target.resolve() and src.name == "b.csv":
            os.kill(os.getpid(), signal.SIGKILL)  # a content swap half done
        real(src, dst)
        if when == "after" and dst == target.resolve():
            os.kill(os.getpid(), signal.SIGKILL)  # in place; the old copy not yet removed
    os.replace = replace
    files = {{"plan.yaml": "new: 1\\n", "a.csv": "new a\\n", "b.csv": "new b\\n"}}
    if when == "midway":
        with folders.atomic_folder(target, "plan") as tmp:
            (tmp / "a.csv").write_text("half")
            os.kill(os.getpid(), signal.SIGKILL)
    os.chdir(target) if when == "content" else None
    folders.write_folder(Path(".") if when == "content" else target, files, "plan")
""").format(wt=WT)


def _killed_write(target: Path, when: str) -> None:
    r = subprocess.run([sys.executable, "-c", _KILL, str(target), when], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == -9, r.stderr  # it did die by SIGKILL


def _old_plan(target: Path) -> dict[str, str]:
    write_folder(target, {"plan.yaml": "old: 1\n", "a.csv": "old a\n"}, "plan")
    return tree(target)


def test_a_sigkill_between_the_swaps_two_renames_is_recovered_by_the_next_command(tmp_path):
    target = tmp_path / "plan"
    old = _old_plan(target)
    _killed_write(target, "between")
    assert not target.exists()  # the state the issue found: no plan folder at all
    assert sorted(p.name[:9] for p in tmp_path.iterdir()) == [".plan.new", ".plan.old"]
    # the next command on it: the old folder back, the stale new one removed, both named
    m = mission(tmp_path)
    r = runner.invoke(app, ["plan", str(m), "-o", str(target), "--landmarks",
                            str(tmp_path / "none.ply")])
    assert r.exit_code == 2  # a missing input, refused after the output was checked ...
    assert tree(target) == old  # ... and the old plan is back, exactly
    assert not hidden(tmp_path)
    # the library call says what it did, one line each
    _killed_write(target, "between")
    with pytest.warns(LeftoverWarning):
        notes = recover_leftovers(target)
    assert tree(target) == old and not hidden(tmp_path)
    assert len(notes) == 2 and "restored the previous folder from .plan.old-" in notes[0]
    assert "removed .plan.new-" in notes[1] and all("\n" not in n for n in notes)


def test_the_next_command_names_what_it_recovered(tmp_path):
    target = tmp_path / "plan"
    _old_plan(target)
    _killed_write(target, "between")
    m = mission(tmp_path)
    r = runner.invoke(app, ["plan", str(m), "-o", str(target)])
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    assert any("restored the previous folder from .plan.old-" in ln for ln in warn), r.stderr
    assert any("removed .plan.new-" in ln for ln in warn), r.stderr
    assert (target / "paths.csv").exists() and not hidden(tmp_path)


def test_an_input_folder_lost_to_a_kill_is_restored_before_it_is_read(outputs, tmp_path):
    w, m = _copy(outputs, tmp_path)
    plan = w / "plan"
    before = tree(plan)
    _killed_write(plan, "between")  # a plan command killed while replacing it
    assert not plan.exists()
    r = runner.invoke(app, ["smooth", str(plan), "-o", str(w / "traj"), "-m", str(m)])
    assert r.exit_code == 0, r.output
    assert any("restored the previous folder from .plan.old-" in ln
               for ln in r.stderr.splitlines() if ln.startswith("warning: ")), r.stderr
    assert tree(plan) == before and not hidden(w)


@pytest.mark.parametrize("when", ["midway", "after"])
def test_stale_temporaries_of_a_killed_write_are_removed(tmp_path, when):
    target = tmp_path / "plan"
    old = _old_plan(target)
    _killed_write(target, when)
    assert hidden(tmp_path)  # a .plan.new-* (killed while building) or .plan.old-* (after)
    with pytest.warns(LeftoverWarning):
        notes = recover_leftovers(target)
    assert len(notes) == 1 and "removed .plan." in notes[0]
    assert not hidden(tmp_path)
    if when == "midway":
        assert tree(target) == old
    else:  # the new folder was in place: it stays
        assert (target / "b.csv").read_text() == "new b\n"


def test_a_killed_content_swap_puts_the_old_contents_back(tmp_path):
    target = tmp_path / "plan"
    old = _old_plan(target)
    _killed_write(target, "content")
    assert hidden(target)  # .covplan-old-* and .covplan-new-* inside it
    with pytest.warns(LeftoverWarning):
        notes = recover_leftovers(target)
    assert tree(target) == old and not hidden(target)
    assert any("put back the previous contents" in n for n in notes)


def test_temporaries_of_a_live_process_or_another_host_are_left_alone(tmp_path):
    target = tmp_path / "plan"
    _old_plan(target)
    host = _owner().split(".")[1]
    other = "000000" if host != "000000" else "ffffff"
    live = [tmp_path / f".plan.new-{os.getppid()}.{host}-abc",  # our parent: running
            tmp_path / f".plan.new-1.{other}-abc", tmp_path / f".plan.old-1.{other}-abc"]
    for p in live:
        p.mkdir()
    assert recover_leftovers(target) == [] and all(p.exists() for p in live)


# ============================================================================ numba's cache

_CACHE = textwrap.dedent("""
    import os, sys, tempfile, warnings
    sys.path.insert(0, {wt!r})
    blocked = [os.path.abspath(b) for b in sys.argv[1:]]
    real = tempfile.TemporaryFile
    def fake(*a, dir=None, **k):  # these folders are read-only (as for any user but root)
        if dir is not None and any(os.path.abspath(dir).startswith(b) for b in blocked):
            raise PermissionError(13, "Permission denied", dir)
        return real(*a, dir=dir, **k)
    tempfile.TemporaryFile = fake
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import numpy as np
        if os.environ.get("PLAIN"):  # numba alone, as covplan used it before
            import numba
            @numba.njit(cache=True)
            def f(x):
                return x + 1
            print("plain", f(1))
            raise SystemExit(0)
        from covplan.extract import geometry as g
        from covplan.plan import _numba
        n, _ = g.pca_normals(np.random.default_rng(0).normal(size=(100, 3)), 8)
    print("mode", _numba.CACHE_MODE, len([w for w in caught if "compiled kernels" in str(w.message)]))
""").format(wt=WT)


def _cache_run(tmp_path: Path, *blocked: str, plain: bool = False) -> subprocess.CompletedProcess:
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_CACHE", "XDG_"))}
    env.update(HOME=str(home), TMPDIR=str(tmp_path))
    if plain:
        env["PLAIN"] = "1"
    return subprocess.run([sys.executable, "-c", _CACHE, *blocked], capture_output=True,
                          text=True, timeout=600, env=env, cwd=str(tmp_path))


def test_the_kernel_cache_falls_back_when_home_and_the_package_are_read_only(tmp_path):
    pkg = str(ROOT / "covplan")
    home = str(tmp_path / "home")
    # numba alone dies on it: the "no locator available"
    plain = _cache_run(tmp_path, home, "/", plain=True)
    assert plain.returncode != 0 and "no locator available" in plain.stderr
    r = _cache_run(tmp_path, pkg, home)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["mode", "fallback", "0"]
    cache = tmp_path / f"covplan-numba-{os.getuid()}"
    assert cache.is_dir() and any(cache.rglob("*.nbi"))
    assert (cache.stat().st_mode & 0o777) == 0o700
    # no writable place at all: no cache, one warning, the kernels still run
    r = _cache_run(tmp_path, pkg, home, str(cache))
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["mode", "none", "1"]
