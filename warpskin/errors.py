"""Exceptions raised to users of warpskin.

Every failure a user can act on is a :class:`WarpskinError`; the CLI turns it
into one line on stderr and an exit status (``exit_code``). Programming errors
stay built-in exceptions (``TypeError``, ``ValueError`` from numpy, ...).
"""

from __future__ import annotations


class WarpskinError(Exception):
    """Base class of every error warpskin reports to a user."""

    exit_code = 1

    def __init__(self, message: str, where: str | None = None):
        super().__init__(message)
        self.message = message
        self.where = where

    def __str__(self) -> str:
        return f"{self.message} ({self.where})" if self.where else self.message


class InputError(WarpskinError):
    """The input file or the options given cannot be used (exit status 2)."""

    exit_code = 2


class OutputError(WarpskinError):
    """The output path cannot be written (exit status 2: found before any work)."""

    exit_code = 2


class SolveError(WarpskinError):
    """A failure during the run: device, memory, numerics (exit status 1)."""

    exit_code = 1
