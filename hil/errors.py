"""Typed errors of the SIL harness.

A mistake the user can fix (a malformed design file, a missing library, a bad option) is an
:class:`~designer.exceptions.ExoUserError`, so ``exo sil`` prints it and exits 2.  A failure
of the harness's own checks (the firmware misbehaving) is a :class:`SilCheckError`.
"""

from __future__ import annotations

from designer.exceptions import ExoUserError

__all__ = ["DesignFileError", "SilBuildError", "SilCheckError", "SilLibraryError"]


class DesignFileError(ExoUserError, ValueError):
    """The design.json given to the harness lacks a key or holds a value of the wrong shape."""


class SilLibraryError(ExoUserError):
    """The SIL shared library is missing or does not export the SIL API."""


class SilBuildError(ExoUserError):
    """Generating the header or compiling the SIL library failed."""


class SilCheckError(Exception):
    """A run finished but one of its checks (deviation, bound) did not hold."""
