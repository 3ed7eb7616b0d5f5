"""One root for every error covplan raises on purpose.

The CLI turns a :class:`CovplanError` into a one-line message on stderr and its
``exit_code``; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import errno


class CovplanError(Exception):
    """Root of covplan's errors. ``exit_code`` is what the CLI exits with."""

    exit_code: int = 2


class InputError(CovplanError):
    """Bad input: a file, a key or a value that is not what was expected (exit 2)."""


class NotConvergedError(CovplanError):
    """A run that was required to converge (``--strict``) did not (exit 3)."""

    exit_code = 3


class DiskError(CovplanError):
    """Writing an output failed for the disk's sake: no space left, quota, I/O error, a
    read-only file system (exit 2). The message names the file and what was kept."""


#: errno values that are the disk's fault, not the input's
DISK_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EIO", "EROFS", "EFBIG")
                        if hasattr(errno, n))


def disk_error(exc: OSError, shown: str, kept: str) -> DiskError:
    """A DiskError for ``exc`` (an OSError whose errno is in DISK_ERRNOS): one line,
    ``<shown>: <what the system said> (<ERRNO>); <kept>``."""
    name = errno.errorcode.get(exc.errno or 0, "")
    why = (exc.strerror or str(exc)).lower() + (f" ({name})" if name else "")
    out = DiskError(f"{shown}: {why}; {kept}" if kept else f"{shown}: {why}")
    out.covplan_why = why  # type: ignore[attr-defined]
    out.covplan_path = None if exc.filename is None else str(exc.filename)  # type: ignore[attr-defined]
    return out


class DependencyError(CovplanError):
    """A required library could not be loaded (exit 2)."""
