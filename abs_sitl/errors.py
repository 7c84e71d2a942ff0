"""The exception hierarchy: each error carries its context, and the CLI maps it to an exit code."""

from __future__ import annotations


class AbsSitlError(Exception):
    """Base of every error abs-sitl raises on purpose."""

    exit_code = 1


class InputError(AbsSitlError):
    """Bad input from the user: a scenario file, a CLI argument, a log file. Exit code 2."""

    exit_code = 2


class ScenarioError(InputError):
    """A scenario file that does not validate; the message names file, line and field."""


class LogFormatError(InputError):
    """A log file that cannot be read at all."""


class NetworkError(InputError):
    """A socket that cannot be opened as asked, e.g. a port already in use."""
