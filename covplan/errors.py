"""One root for every error covplan raises on purpose.

The CLI turns a :class:`CovplanError` into a one-line message on stderr and its
``exit_code``; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class CovplanError(Exception):
    """Root of covplan's errors. ``exit_code`` is what the CLI exits with."""

    exit_code: int = 2


class InputError(CovplanError):
    """Bad input: a file, a key or a value that is not what was expected (exit 2)."""


class NotConvergedError(CovplanError):
    """A run that was required to converge (``--strict``) did not (exit 3)."""

    exit_code = 3


class DependencyError(CovplanError):
    """A required library could not be loaded (exit 2)."""
