"""Errors raised by dsreplay.

Every error a user can cause derives from :class:`DsreplayError`; the CLI turns these into a
one-line message and exit code 2. Anything else escaping the library is a bug.
"""

from __future__ import annotations


class DsreplayError(Exception):
    """Base class of all dsreplay errors caused by input, configuration or data."""


class ConfigError(DsreplayError, ValueError):
    """A hyper-parameter, parameter spec or config key is invalid.

    ``field`` names the offending field (for example ``"adaptation.epsilon"``).
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


class DataError(DsreplayError, ValueError):
    """Streams are empty, too short, misaligned or otherwise unusable."""


class LogError(DsreplayError):
    """A log file cannot be opened or read (format, corruption, missing topic)."""


class StreamSelectionError(LogError):
    """Streams cannot be chosen without a guess: ambiguous or missing topics."""


class DivergenceError(DataError):
    """The adaptation law produced non-finite parameters (step or rate too large)."""
