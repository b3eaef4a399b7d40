"""The machinery behind the simulator's speed: native code, its cache and fallback, and the stiffness control.

No timings are asserted here (``scripts/bench_simulate.py`` measures them); these tests check that the fast paths
compute what the slow ones do and that the safety rules hold.
"""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hybridcert.models import compiled as native
from hybridcert.models.automaton import Mode
from hybridcert.models.errors import SimulationError
from hybridcert.models.parameters import load_params
from hybridcert.models.plant import (
    BRAKE_DIRECTION_SPEED_RAD_S,
    DEFAULT_CHUNK_STEPS,
    DRIVER_SOURCE,
    IX,
    _generic_functions,
    build_plant,
    clear_function_cache,
)
from hybridcert.models.reference import STATE_SCALE, simulate_reference
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import sample_indices
from hybridcert.models.simulate import RK4_STABILITY_LIMIT, SimulationOptions, initial_state, simulate

HAVE_COMPILER = native.find_compiler() is not None
needs_compiler = pytest.mark.skipif(not HAVE_COMPILER, reason="no C compiler (gcc, cc) on PATH")


@pytest.fixture
def fresh_functions():
    """Forget the process's built plant functions before and after the test (the on-disk cache is untouched)."""
    clear_function_cache()
    yield
    clear_function_cache()


@pytest.fixture(scope="module")
def long_tip_out():
    """A tip-out long enough for the vehicle to stop: the tyre's slip stiffness makes the plant stiff."""
    plant = build_plant(load_params())
    return plant, simulate(plant, get_scenario("tip-out", duration_s=8.0))


def _assert_same_run(a, b, rtol=1e-12):
    assert a.t_s.shape == b.t_s.shape
    assert np.array_equal(a.on_grid, b.on_grid)
    assert np.array_equal(a.mode, b.mode)
    assert_allclose(a.t_s, b.t_s, rtol=0, atol=1e-15)
    scale = np.maximum(np.ptp(a.x, axis=0), 1e-9 * np.asarray(STATE_SCALE))
    assert_allclose(a.x / scale, b.x / scale, rtol=0, atol=rtol)
    assert_allclose(a.signals, b.signals, rtol=rtol, atol=1e-9)
    assert [(s.source, s.target) for s in a.switches] == [(s.source, s.target) for s in b.switches]
    assert_allclose([s.time_s for s in a.switches], [s.time_s for s in b.switches], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# native code against the virtual machine


@needs_compiler
@pytest.mark.parametrize(("scenario", "duration_s"), [("tip-out", 5.0), ("sine", 6.0), ("tip-out", 8.0)])
@pytest.mark.parametrize("damping", [30.0, 0.0])
def test_native_and_virtual_machine_agree(scenario, duration_s, damping):
    """Same operations in the same order, and the same step decisions (the 8 s tip-out shrinks the step near
    standstill): the two backends agree to rounding."""
    params = load_params().with_overrides({"driveline": {"half_shaft_damping_N_m_s_per_rad": damping}})
    fast, slow = build_plant(params), build_plant(params, compiled=False)
    assert fast.backend == "native" and fast.driver is not None
    assert slow.backend == "vm" and slow.driver is None
    sc = get_scenario(scenario, duration_s=duration_s)
    a, b = simulate(fast, sc), simulate(slow, sc)
    _assert_same_run(a, b)
    assert a.n_steps == b.n_steps and np.array_equal(a.integration_step_s, b.integration_step_s)


@needs_compiler
def test_native_functions_equal_the_virtual_machine_pointwise():
    """Each bound function (vector field, Jacobian, step, guards, signals) at random states, in every mode."""
    params = load_params()
    fast, slow = build_plant(params), build_plant(params, compiled=False)
    rng = np.random.default_rng(np.random.SeedSequence(7))
    X = rng.uniform([-200, -50, -5, -0.1, -0.02, -2, 0], [200, 1200, 80, 0.1, 0.02, 30, 5e6], size=(50, 7))
    W = rng.uniform([-300, 0], [300, 5e6], size=(50, 2))
    for mode in Mode:
        f, s = fast.modes[mode], slow.modes[mode]
        for x, w in zip(X, W, strict=True):
            for name, args in (("rhs", (x, w)), ("jacobian", (x, w)), ("guards", (x,)), ("signals", (x, w)),
                               ("step", (x, np.column_stack([w, w, w]), 1e-3))):
                a, b = getattr(f, name)(*args), getattr(s, name)(*args)
                for u, v in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,),
                                strict=True):
                    assert_allclose(np.array(u), np.array(v), rtol=1e-13, atol=1e-12, err_msg=f"{mode} {name}")


def test_parameter_sets_share_one_set_of_functions():
    """The generated code is parameter-generic: another parameter set reuses the loaded library."""
    a = build_plant(load_params())
    b = build_plant(load_params().with_overrides({"driveline": {"half_shaft_damping_N_m_s_per_rad": 0.0},
                                                  "vehicle": {"mass_kg": 1500.0}}))
    assert a.build == b.build  # the same library (or the same virtual machine functions)
    assert b.constants.c == 0.0 and a.constants.c == 30.0
    assert not np.array_equal(a.parameter_vector, b.parameter_vector)


def test_plant_pickles_as_its_recipe():
    plant = build_plant(load_params())
    copy = pickle.loads(pickle.dumps(plant))
    assert copy.params == plant.params and copy.backend == plant.backend
    _assert_same_run(simulate(plant, get_scenario("tip-in", duration_s=1.5)),
                     simulate(copy, get_scenario("tip-in", duration_s=1.5)), rtol=0.0)


# ---------------------------------------------------------------------------------------------------------------
# the on-disk cache and the fallback


@needs_compiler
def test_second_build_loads_the_cached_library_without_compiling(tmp_path, monkeypatch, fresh_functions):
    monkeypatch.setenv(native.CACHE_DIR_ENV, str(tmp_path))
    first = build_plant(load_params())
    assert first.backend == "native" and first.build.compiled
    library = first.build.library
    assert library is not None and library.parent == tmp_path and library.exists()
    # only the library and its source are left: no temporary files
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".c", ".so"]
    stamp = library.stat().st_mtime_ns

    clear_function_cache()

    def no_compiling(*args, **kwargs):
        raise AssertionError("the cached library should have been loaded")

    monkeypatch.setattr(native, "compile_shared_library", no_compiling)
    second = build_plant(load_params())
    assert second.backend == "native" and not second.build.compiled
    assert second.build.library == library and library.stat().st_mtime_ns == stamp
    assert second.build.source_sha256 == first.build.source_sha256
    _assert_same_run(simulate(first, get_scenario("tip-out")), simulate(second, get_scenario("tip-out")), rtol=0.0)


@needs_compiler
def test_a_damaged_cache_entry_is_rebuilt(tmp_path, monkeypatch, fresh_functions):
    """A library file that cannot be loaded (say, truncated by a full disk) is compiled again."""
    monkeypatch.setenv(native.CACHE_DIR_ENV, str(tmp_path))
    source = native.generate_source(_generic_functions(DEFAULT_CHUNK_STEPS), "hybridcert_plant", DRIVER_SOURCE)
    library = native.library_path(source, "hybridcert_plant")
    assert library is not None and library.parent == tmp_path
    library.write_bytes(b"not a shared library")
    plant = build_plant(load_params())
    assert plant.backend == "native" and plant.build.compiled and plant.build.library == library
    assert len(simulate(plant, get_scenario("tip-in", duration_s=1.5)).switches) >= 2


def test_compilation_disabled_by_environment_uses_the_virtual_machine(monkeypatch, fresh_functions):
    monkeypatch.setenv(native.COMPILE_ENV, "0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an explicit choice: no warning
        plant = build_plant(load_params())
    assert plant.backend == "vm" and plant.driver is None and native.COMPILE_ENV in plant.build.reason
    result = simulate(plant, get_scenario("tip-out"))
    assert [s.target for s in result.switches][:2] == [Mode.TRAVERSE, Mode.NEGATIVE_CONTACT]
    if HAVE_COMPILER:
        monkeypatch.delenv(native.COMPILE_ENV)
        clear_function_cache()
        _assert_same_run(result, simulate(build_plant(load_params()), get_scenario("tip-out")))


def test_failing_compiler_falls_back_with_one_warning(tmp_path, monkeypatch, fresh_functions):
    fake = tmp_path / "broken-cc"
    fake.write_text("#!/bin/sh\necho 'broken-cc: cannot compile' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setenv(native.COMPILER_ENV, str(fake))
    monkeypatch.setenv(native.CACHE_DIR_ENV, str(tmp_path / "cache"))
    with pytest.warns(native.CompilationWarning, match="compilation failed") as record:
        plant = build_plant(load_params())
    assert len(record) == 1 and "\n" not in str(record[0].message)
    assert plant.backend == "vm"
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half-written left behind
    build_plant(load_params())  # the process remembers: no second warning, no second attempt
    result = simulate(plant, get_scenario("tip-in", duration_s=1.5))
    assert len(result.switches) >= 2


def test_missing_compiler_falls_back(monkeypatch, fresh_functions):
    monkeypatch.setattr(native, "find_compiler", lambda: None)
    with pytest.warns(native.CompilationWarning, match="no C compiler"):
        plant = build_plant(load_params())
    assert plant.backend == "vm"


def test_compile_flags_keep_ieee_arithmetic():
    assert "-ffast-math" not in native.COMPILE_FLAGS and "-ffp-contract=off" in native.COMPILE_FLAGS
    assert not any(flag.startswith("-march") or "unsafe" in flag for flag in native.COMPILE_FLAGS)


def test_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(native.CACHE_DIR_ENV, str(tmp_path / "x"))
    assert native.cache_dir() == tmp_path / "x"
    monkeypatch.delenv(native.CACHE_DIR_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert native.cache_dir() == tmp_path / "xdg" / "hybridcert"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert native.cache_dir() == Path.home() / ".cache" / "hybridcert"


# ---------------------------------------------------------------------------------------------------------------
# stiffness control


def test_step_shrinks_near_standstill_and_the_grid_stays_aligned(long_tip_out):
    plant, r = long_tip_out
    assert r.state("v")[-1] < 0.05  # the vehicle has stopped
    assert r.min_integration_step_s < r.step_s / 10  # rho ~ 1e4 /s: the step had to shrink
    assert r.integration_step_s[r.t_s < 5.0].min() == r.step_s  # ... only where needed
    # every integration step divides the grid step
    m = r.step_s / r.integration_step_s
    assert_allclose(m, np.round(m), rtol=0, atol=1e-9)
    # the grid is uniform and the sensor samples are exactly the rows at multiples of Ts
    t_grid = r.t_s[r.on_grid]
    assert_allclose(np.diff(t_grid), r.step_s, rtol=1e-9)
    Ts = plant.params.sensors.sample_time_s
    rows = sample_indices(r, Ts)
    assert_allclose(r.t_s[rows], np.arange(rows.size) * Ts, rtol=0, atol=1e-12)
    assert rows.size == round(8.0 / Ts) + 1


def test_h_rho_never_exceeds_the_stiffness_margin(long_tip_out):
    """At the recorded states, the step that reached them times the spectral radius there stays below the margin
    (checked where the stiffness changes, after the tip-out)."""
    plant, r = long_tip_out
    margin = r.options.stiffness_margin
    assert margin < RK4_STABILITY_LIMIT
    rows = np.flatnonzero(r.on_grid & (r.t_s >= 4.0))[::2]
    h_rho = np.array([r.integration_step_s[j] * plant.spectral_radius(r.x[j], r.w[j], Mode(int(r.mode[j])))
                      for j in rows])
    assert h_rho.max() <= margin
    assert h_rho.max() > 0.5 * r.options.stiffness_margin / r.options.step_growth_allowance  # the bound is used


def test_stiff_run_still_agrees_with_the_reference(long_tip_out):
    plant, r = long_tip_out
    scenario = get_scenario("tip-out", duration_s=8.0)
    x0, mode0 = initial_state(plant, scenario)
    ref = simulate_reference(plant.params, scenario, x0, mode0, method="Radau", rtol=1e-9)
    on_grid = ref.sample(r.t_s[r.on_grid])
    scale = np.maximum(np.ptp(on_grid.x, axis=0), 1e-9 * np.asarray(STATE_SCALE))
    assert np.max(np.abs(r.x[r.on_grid] - on_grid.x) / scale) < 1e-5
    assert [(s.source, s.target) for s in r.switches] == [(s.source, s.target) for s in ref.switches]
    assert_allclose([s.time_s for s in r.switches], [s.time_s for s in ref.switches], rtol=0, atol=1e-7)


def test_small_slip_floor_makes_the_step_smaller_still():
    params = load_params().with_overrides({"tyre": {"slip_speed_floor_m_s": 0.1}})
    plant = build_plant(params)
    r = simulate(plant, get_scenario("tip-out", duration_s=8.0))
    assert r.min_integration_step_s < 2e-5  # the default floor (0.5 m/s) needs ~5e-5 s
    j = int(np.argmin(r.integration_step_s))
    h_rho = r.integration_step_s[j] * plant.spectral_radius(r.x[j], r.w[j], Mode(int(r.mode[j])))
    assert h_rho <= r.options.stiffness_margin


def test_a_too_large_step_is_rejected_and_refined(long_tip_out):
    """With the step chosen right at the margin (no growth allowance) a growing rho breaks the margin between two
    checks: those steps are integrated again with a smaller step, and the run ends where the default one does."""
    plant, default = long_tip_out
    options = SimulationOptions(step_growth_allowance=1.0)
    r = simulate(plant, get_scenario("tip-out", duration_s=8.0), options=options)
    assert r.n_rejected_chunks >= 1
    assert r.min_integration_step_s < r.step_s / 10
    scale = np.maximum(np.ptp(default.x, axis=0), 1e-9 * np.asarray(STATE_SCALE))
    assert_allclose(r.x[-1] / scale, default.x[-1] / scale, rtol=0, atol=1e-4)


@pytest.mark.parametrize("bad", [{"stiffness_margin": 2.9}, {"stiffness_margin": 0.0},
                                 {"step_growth_allowance": 0.5}, {"max_step_s": 0.0},
                                 {"stiffness_check_steps": 0}, {"event_tolerance_s": 0.0}])
def test_options_are_validated(bad):
    with pytest.raises(ValueError):
        SimulationOptions(**bad)


# ---------------------------------------------------------------------------------------------------------------
# recorded signals


def test_recorded_brake_torque_is_the_applied_signed_one(long_tip_out):
    plant, r = long_tip_out
    K = plant.constants
    expected = K.brake_gain * r.state("p_FW") * np.tanh(r.state("omega_w") / BRAKE_DIRECTION_SPEED_RAD_S)
    assert_allclose(r.signal("T_hb"), expected, rtol=1e-12, atol=1e-9)
    backwards = r.state("omega_w") < 0
    assert backwards.any() and np.all(r.signal("T_hb")[backwards] < 0)  # it opposes the rotation


def test_signals_of_every_row_match_a_direct_evaluation(long_tip_out):
    """The chunks deliver most rows' signals as a by-product of the next step; check them all against the
    signals function, including the rows at switching instants and after refinements."""
    plant, r = long_tip_out
    rows = np.r_[np.flatnonzero(~r.on_grid), np.arange(0, r.t_s.size, 7), r.t_s.size - 1]
    for j in rows:
        expected = np.array(plant.modes[Mode(int(r.mode[j]))].signals(r.x[j], r.w[j])).ravel()
        assert_allclose(r.signals[j], expected, rtol=1e-12, atol=1e-9, err_msg=f"row {j}")
    assert np.all(r.x[r.mode == int(Mode.POSITIVE_CONTACT), IX["theta_b"]] == plant.constants.alpha)


def test_simulate_accepts_a_given_initial_state():
    plant = build_plant(load_params())
    scenario = get_scenario("tip-out")
    x0, mode0 = initial_state(plant, scenario)
    _assert_same_run(simulate(plant, scenario), simulate(plant, scenario, initial=(x0, mode0)), rtol=0.0)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_non_finite_state_is_an_error(compiled):
    plant = build_plant(load_params(), compiled=compiled)
    x0, mode0 = initial_state(plant, get_scenario("tip-out"))
    with pytest.raises(SimulationError, match="non-finite"):
        simulate(plant, get_scenario("tip-out", duration_s=0.1), initial=(np.full(7, np.nan), mode0))
    bad = x0.copy()
    bad[IX["p_FW"]] = 1e308  # overflows to inf in the first step
    with pytest.raises(SimulationError, match="non-finite"):
        simulate(plant, get_scenario("tip-out", duration_s=0.1), initial=(bad, mode0),
                 options=SimulationOptions(max_substeps=64))
