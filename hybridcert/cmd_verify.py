"""Commands of the observer pipeline that register themselves on the `hybridcert` app (see hybridcert/cli.py)."""

from __future__ import annotations
