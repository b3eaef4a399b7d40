"""Session fixtures: the default design and the paper's tip-out are built once (helpers in tests/support.py)."""

from __future__ import annotations

import pytest

from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_simulation, default_gain_document, default_synthesis


@pytest.fixture(scope="session")
def tip_out():
    return cached_simulation("default", "tip-out")


@pytest.fixture(scope="session")
def default_design():
    """The default parameters and spec, synthesized once for the whole session (a ``SynthesisResult``)."""
    return default_synthesis()


@pytest.fixture(scope="session")
def gain_document(default_design):
    """The default typed gain document."""
    return default_gain_document()


@pytest.fixture(scope="session")
def gain_file(tmp_path_factory, default_design):
    """The default gain document written once to a session folder; tests must not change the file."""
    path = tmp_path_factory.mktemp("default_design") / "gains.yaml"
    write_gain_file(path, default_design.gains)
    return path
