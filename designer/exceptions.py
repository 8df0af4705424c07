"""Typed errors. A user mistake is an :class:`ExoUserError`: the CLI prints it and exits 2."""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "DesignDimension",
    "ExoUserError",
    "InfeasibleDesign",
    "VerificationFailed",
]


class ExoUserError(Exception):
    """An error the user can fix; its message says what, where and how."""


class ConfigError(ExoUserError, ValueError):
    """The config file is malformed or names impossible values."""


class DesignDimension(ExoUserError, ValueError):
    """Matrices or vectors of the wrong shape were given."""


class InfeasibleDesign(ExoUserError):
    """No design meets the requested target or constraints."""


class VerificationFailed(Exception):
    """A computed design failed its own verification; it is not written."""
