"""Errors a user can act on. The CLI prints them as one line, without a traceback."""


class HevtwinError(Exception):
    """Base class of user-facing errors."""


class ScenarioError(HevtwinError, ValueError):
    """A scenario, study or override is malformed: the message names the key."""


class SimulationError(HevtwinError, RuntimeError):
    """The run failed (diverged, non-finite state): the message names time and quantity."""


class OutputError(HevtwinError, OSError):
    """An output place is unusable or would lose a user's file: the message names the path."""
