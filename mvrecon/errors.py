"""The project's exception types.

Every failure a user can cause (a bad file, a bad option, a request too large for
the machine) raises a subclass of :class:`MvreconError` whose message is one line
naming the input and saying what to do. The CLI prints that line and exits 2.
"""

from __future__ import annotations


class MvreconError(Exception):
    """Base class of every error mvrecon raises on purpose."""


class DatasetError(MvreconError):
    """A dataset (or one of its files) cannot be read or is inconsistent."""


class InputError(MvreconError, ValueError):
    """An argument or option has an invalid value."""


class ConfigurationError(MvreconError):
    """The cameras or scene do not allow the requested method (e.g. no visibility order)."""


class MemoryLimitError(MvreconError, MemoryError):
    """A request would allocate more memory than the configured share of the machine."""
