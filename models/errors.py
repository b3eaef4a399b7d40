"""Domain exceptions. Each subclasses ValueError and carries one line that names the bad field or file."""

from __future__ import annotations

from hybridcert.base import HybridcertInputError


class ParameterError(HybridcertInputError):
    """A parameter file that is missing, unreadable, malformed, or physically invalid."""


class ScenarioError(HybridcertInputError):
    """An unknown scenario or an invalid scenario setting."""


class SimulationError(RuntimeError):
    """The simulator could not continue (for instance a Zeno sequence of mode switches)."""
