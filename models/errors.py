"""Domain exceptions. Each subclasses ValueError and carries one line that names the bad field or file."""

from __future__ import annotations


class HybridcertInputError(ValueError):
    """Bad user input (a file, a field, a name). The message is one line, fit for a terminal."""


class ParameterError(HybridcertInputError):
    """A parameter file that is missing, unreadable, malformed, or physically invalid."""


class ScenarioError(HybridcertInputError):
    """An unknown scenario or an invalid scenario setting."""


class SimulationError(RuntimeError):
    """The simulator could not continue (for instance a Zeno sequence of mode switches)."""
