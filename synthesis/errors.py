"""Synthesis errors: an infeasible or inconsistent design spec, explained in one line."""

from __future__ import annotations

from hybridcert.base import HybridcertInputError


class SynthesisError(HybridcertInputError):
    """No gain meets the spec (which mode, which inequality, the best value, what would make it feasible)."""
