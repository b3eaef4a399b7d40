"""The C engine's switch events (observer.c_engine.CObserverEngine.switch_events) against the numpy observer's:
the same samples, modes and mechanisms on the bundled scenarios, with other runtime options, from every initial
mode (hundreds of switches from the wrong side), and through the residual indicators; the mechanism names are
those of certificates.identification; the ``--engine`` option is declared once for replay and verify."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from hybridcert.certificates.identification import MECHANISMS
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer import c_engine
from hybridcert.observer.c_engine import SWITCH_MECHANISMS, CObserverEngine, switch_events
from hybridcert.observer.gainfile import MODE_LABELS
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from tests.support import cached_plant, default_gain_document

needs_compiler = pytest.mark.skipif(c_engine.find_compiler() is None, reason="no C compiler")

RESIDUALS_ONLY_INTO_CONTACT = ObserverOptions(impact_evidence=1e9, impact_timeout_samples=10**6,
                                              guard_theta_margin_rad=0.0, guard_margin_N_m=1e6,
                                              guard_min_margin_N_m=1e6)
"""No impact evidence, no flank timeout, no guard: the traverse is left by the residual indicators alone."""


@functools.cache
def _columns(scenario: str, seed: int = 2, noise: bool = True) -> dict[str, np.ndarray]:
    from hybridcert.models.scenarios import get_scenario

    m = measure(simulate(cached_plant("default"), get_scenario(scenario)), load_params().sensors, seed=seed,
                noise=noise)
    return {name: np.asarray(values, dtype=float) for name, values in m.columns.items()}


@functools.cache
def _engine(options: ObserverOptions | None = None) -> CObserverEngine:
    return CObserverEngine(default_gain_document(), options)


def _numpy_events(columns: dict[str, np.ndarray], options: ObserverOptions | None, mode: str | None
                  ) -> tuple[dict[str, np.ndarray], list[dict[str, object]]]:
    observer = HybridStateObserver(default_gain_document(), options)
    observer.reset(mode=mode)
    return observer.run(columns), observer.switch_events


def test_mechanism_names_are_the_identification_names():
    named = {name for names in MECHANISMS.values() for name in names}
    assert SWITCH_MECHANISMS[0] is None and set(SWITCH_MECHANISMS[1:]) == named
    assert len(SWITCH_MECHANISMS) == len(named) + 1


def test_switch_events_from_codes():
    codes = np.array([2, 2, 1, 1, 0, 0], dtype=np.int8)
    why = np.array([0, 0, 1, 0, 4, 0], dtype=np.int8)
    assert switch_events(codes, why, 2) == [
        {"sample": 2, "from": "positive_contact", "to": "traverse", "mechanism": "guard: filtered T_hs^ past zero"},
        {"sample": 4, "from": "traverse", "to": "negative_contact", "mechanism": "impact evidence at the flank"}]
    assert switch_events(np.array([1], dtype=np.int8), np.array([3], dtype=np.int8), 2)[0]["from"] == MODE_LABELS[2]


@needs_compiler
@pytest.mark.parametrize("scenario", ["tip-out", "sine", "tip-in-out", "tip-in"])
@pytest.mark.parametrize("noise", [True, False])
def test_switch_events_equal_numpy(scenario, noise):
    columns = _columns(scenario, noise=noise)
    ref, events = _numpy_events(columns, None, None)
    engine = _engine()
    got = engine.run(columns)
    np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])
    assert events and engine.switch_events == events
    changes = np.flatnonzero(ref["mode_hat"][1:] != ref["mode_hat"][:-1]) + 1  # a switch is where the mode changes
    assert [e["sample"] for e in events] == changes.tolist()


@needs_compiler
@pytest.mark.parametrize("mode", MODE_LABELS)
@pytest.mark.parametrize("options", [None, ObserverOptions(confirm_samples=1, guard_theta_margin_rad=0.2e-3)],
                         ids=["default", "other"])
def test_switch_events_from_every_initial_mode(mode, options):
    """Started on the wrong side, the observer switches hundreds of times, by every mechanism but the residuals."""
    seen: set[object] = set()
    for scenario in ("tip-out", "sine"):
        columns = _columns(scenario)
        ref, events = _numpy_events(columns, options, mode)
        engine = _engine(options)
        got = engine.run(columns, mode=mode)
        np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])
        assert engine.switch_events == events
        seen |= {e["mechanism"] for e in events}
    assert len(seen) >= 3


@needs_compiler
def test_residual_indicators_into_contact():
    columns = _columns("tip-in")
    ref, events = _numpy_events(columns, RESIDUALS_ONLY_INTO_CONTACT, "traverse")
    engine = _engine(RESIDUALS_ONLY_INTO_CONTACT)
    got = engine.run(columns, mode="traverse")
    np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])
    assert [e["mechanism"] for e in events] == ["residual indicators"]
    assert engine.switch_events == events


@needs_compiler
def test_switch_events_of_an_empty_log_and_every_mechanism_seen():
    engine = _engine()
    engine.run({name: values[:0] for name, values in _columns("sine").items()})
    assert engine.switch_events == []
    seen = set()
    for scenario, options, mode in (("tip-in-out", None, None), ("sine", None, "traverse"),
                                    ("tip-in", RESIDUALS_ONLY_INTO_CONTACT, "traverse")):
        e = _engine(options)
        e.run(_columns(scenario), mode=mode)
        seen |= {ev["mechanism"] for ev in e.switch_events}
    # every mechanism (the residual indicators into contact only: no bundled scenario leaves contact by them)
    assert seen == set(SWITCH_MECHANISMS[1:])


def test_engine_option_is_one_declaration():
    """``--engine`` is declared once (hybridcert.options), with the values of the C engine and the fleet."""
    import typer.main
    from typer import _click as click

    import hybridcert.cli as cli
    from hybridcert import fleet, options

    assert options.ENGINE_NAMES == c_engine.ENGINES == fleet.ENGINES
    group = typer.main.get_command(cli.app)
    ctx = click.Context(group)
    commands = {name: group.get_command(ctx, name) for name in ("replay", "verify")}
    helps = {name: next(p.help for p in command.params if "--engine" in p.opts) for name, command in commands.items()}
    assert helps == dict.fromkeys(commands, options.ENGINE_HELP)
