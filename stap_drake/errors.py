"""The one error type that bad user input raises, below every seam.

Each seam validates its own configuration and raises :class:`ScenarioError`
with the field's dotted path in the message; the CLI prints that one line and
exits with status 2.
"""


class ScenarioError(ValueError):
    """A scenario (or a seam's part of it) is malformed; the message names the field."""


class SimulationError(RuntimeError):
    """The simulated plant failed during a run (Drake's discrete solver did not
    converge); the message is one line, with what to look at. The CLI prints it and
    exits with status 4."""


def check_positive(value, where: str) -> None:
    """Raises ScenarioError naming ``where`` unless ``value > 0``."""
    if not value > 0:
        raise ScenarioError(f"{where}: must be > 0, got {value}")
