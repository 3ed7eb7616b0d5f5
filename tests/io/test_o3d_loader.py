"""open3d must import, and `covplan extract` must run, on a machine without libusb-1.0.

Fresh Debian/Ubuntu images lack the system library open3d links. Where this machine has
it, the test hides it in a private mount namespace (a bind mount of /dev/null over it) and
first checks that a bare `import open3d` then really fails.
"""

from __future__ import annotations

import builtins
import glob
import shutil
import subprocess
import sys

import pytest
from cp_helpers import ROOT

from covplan.errors import DependencyError
from covplan.io import _o3d

SYSTEM_LIBS = sorted(set(glob.glob("/lib/*/libusb-1.0.so*") + glob.glob("/usr/lib/*/libusb-1.0.so*")))


def _run_without_system_libusb(code: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", code]
    if SYSTEM_LIBS:
        assert shutil.which("unshare"), "unshare (util-linux) is needed to hide the system libusb"
        mounts = " && ".join(f"mount --bind /dev/null {p}" for p in SYSTEM_LIBS)
        script = f"{mounts} && exec \"$@\""
        cmd = ["unshare", "-m", "sh", "-c", script, "sh", *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_bare_open3d_fails_without_system_libusb():
    r = _run_without_system_libusb("import open3d")
    assert r.returncode != 0 and "libusb" in r.stderr, (r.returncode, r.stderr[-500:])


def test_covplan_extract_runs_without_system_libusb(tmp_path):
    code = (
        "import sys\n"
        "from covplan.cli import app\n"
        f"sys.argv = ['covplan', 'extract', 'examples/tower.stl', '-o', r'{tmp_path}/t.ply',"
        " '--voxel', '1.0']\n"
        "app()\n"
    )
    r = _run_without_system_libusb(code)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "t.ply").exists()


def test_load_failure_is_one_line_dependency_error(monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "open3d":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file")
        return real_import(name, *args, **kwargs)

    _o3d.o3d.cache_clear()
    monkeypatch.setattr(builtins, "__import__", fake_import)
    try:
        with pytest.raises(DependencyError, match="cannot load open3d") as exc:
            _o3d.o3d()
        assert "\n" not in str(exc.value)
    finally:
        monkeypatch.undo()
        _o3d.o3d.cache_clear()
