"""Exceptions for expected failures: bad input files, arguments and models.

The CLI turns these into a one-line message and exit status 2, with no traceback.
"""


class NfarmError(Exception):
    """Base of every error nfarm raises on purpose."""


class InputError(NfarmError, ValueError):
    """A file, argument or array that does not meet its documented format."""


class Terminated(KeyboardInterrupt):
    """Raised by the CLI's SIGTERM handler, so a terminated command unwinds like Ctrl-C."""
