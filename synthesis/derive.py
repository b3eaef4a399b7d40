"""A design spec derived from the car: what the shipped default spec writes by hand, measured on the car itself.

``synthesize --params CAR`` without ``--spec`` derives (and with ``--spec`` merges the file over the derivation):

- the **envelope** (``envelope.*``): the maxima that ``verify`` measures (:func:`envelope_measurements`) over the
  car's own simulated scenarios (tip-out, sine, tip-in, tip-in-out, noise-free), times :data:`ENVELOPE_MARGIN`;
- the **load-rate bound** ``load_rate_bound_N_m_per_s``: the largest unknown load rate d of the observer model
  along those runs, measured as ``verify`` measures it, plus what the brake-pressure noise at ``noise_sigmas``
  adds to it (the observer's brake input is measured), times :data:`LOAD_RATE_MARGIN`;
- **D** (``min_dwell_s``): the shortest time between two transitions of those runs (a traverse, or a rebound
  stay) over :data:`DWELL_MARGIN`, on whole samples;
- **Delta** (``detection_delay_s``): half of D (the default spec's ratio), and at least :data:`DELAY_MARGIN`
  times the shortest Delta that Proposition 1 certifies on every generator (the certifiable detection decay under
  the derived envelope); refused when that does not fit below D;
- **lambda_req** (``convergence_rate_per_s``): the highest rate at which the asked estimation design certifies as
  asked (no warning, no fallback). Each candidate gain family's per-cycle contraction rho does not depend on
  lambda_req (lambda_req only sets rho_required = e^(-lambda_req D)), so the closed form
  ``lambda_max = -ln(min rho) / D`` over the candidates the design tries first brackets it; it is taken times
  :data:`RATE_MARGIN`, rounded down to three digits, and confirmed by the synthesis itself (bisection below it if
  the synthesis does not certify there).

The bundled car keeps the shipped default spec (``synthesize`` without ``--params``). Everything here is a pure
function of the parameters and the given partial spec: it simulates and solves, but reads and prints nothing.
:func:`nearest_feasible` computes, for a spec that does not certify as asked, the nearest value of each lever that
does, and leaves out the levers that do not change the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from hybridcert.base import deep_merge
from hybridcert.models.automaton import Mode, contact_side
from hybridcert.models.mode_models import load_rate_offset, mode_models
from hybridcert.models.parameters import PowertrainParams
from hybridcert.synthesis import design as dz
from hybridcert.synthesis.spec import DesignSpec, SpecError, default_spec, spec_from_mapping

SCENARIOS = ("tip-out", "sine", "tip-in", "tip-in-out")
"""The car's own runs that the envelope, the load rate and the stays are measured on (their default settings)."""
ENVELOPE_MARGIN = 1.5
"""Envelope bound = 1.5 x the largest value measured on the runs (a quantity the runs never excite, such as the
brake torque of a car that never brakes, gets :data:`ENVELOPE_FLOOR` instead)."""
ENVELOPE_FLOOR = {"T_m_N_m": 1.0, "omega_m_rad_s": 1.0, "twist_rate_rad_s": 0.01, "T_hs_N_m": 1.0,
                  "T_load_N_m": 1.0, "T_m_ref_N_m": 1.0, "T_hb_N_m": 1.0, "T_hs_jump_N_m": 0.0, "T_m_lag_N_m": 1.0,
                  "motor_acceleration_rad_s2": 1.0, "wheel_acceleration_rad_s2": 0.1, "T_m_ref_rate_N_m_per_s": 0.0,
                  "p_FW_rate_Pa_per_s": 0.0}
LOAD_RATE_MARGIN = 2.0
"""Load-rate bound = 2 x the largest measured unknown load rate (with the brake-noise term)."""
DWELL_MARGIN = 2.0
"""D = the shortest stay / 2: on the bundled car its 40.1 ms tip-in traverse gives the default's 20 ms."""
DWELL_MARGIN_MIN = 1.2
"""When D = shortest stay / 2 leaves no room for a certified Delta below it (a car whose impacts rebound), D may go up
to the shortest stay / 1.2, on whole samples, and the table says so."""
DELAY_MARGIN = 1.5
"""Delta >= 1.5 x the shortest certified Delta."""
RATE_MARGIN = 0.99
"""lambda_req = 0.99 x lambda_max (rounded down to three digits): rho stays 1 % of lambda D below rho_required."""
MIN_LAMBDA_D = 1.0
"""The derived rate keeps at least the shipped default's per-cycle requirement, rho <= e^-1 (50 1/s x 20 ms): when
the asked estimation design reaches less, the next design is tried (module doc)."""
MAX_BISECTION_CALLS = 4
"""Syntheses the rate's bisection may spend when the closed form's rate does not certify (it has not happened)."""


@dataclass(frozen=True)
class Choice:
    """One derived (or given) spec value: what, from what, with which margin."""

    key: str
    value: float
    unit: str
    source: str
    margin: str


@dataclass(frozen=True)
class CarRuns:
    """What the car's own runs show: per scenario its envelope maxima, unknown load rate and stays."""

    envelope: dict[str, tuple[float, str]]  # key -> (max over the runs, the scenario)
    load_rate_N_m_per_s: tuple[float, str]  # max |d| noise-free, and where
    brake_noise_load_rate_N_m_per_s: float  # what the p_FW noise at noise_sigmas adds to |d|
    shortest_stay_s: tuple[float, str]  # min time between two transitions, and where
    traverse_s: dict[str, tuple[float, ...]]  # per scenario, the traverse stays


@dataclass(frozen=True)
class DerivedSpec:
    """The derived spec, the table of its choices, and the runs and numbers it came from."""

    spec: DesignSpec
    choices: tuple[Choice, ...]
    runs: CarRuns
    shortest_certified_delay_s: float
    rate_bound_per_s: float  # the closed form lambda_max of the asked design
    synthesis: Any = field(default=None, repr=False)  # the confirming SynthesisResult (None: not run)
    synthesis_calls: int = 0


def _round_down(value: float, digits: int = 3) -> float:
    if value <= 0 or not math.isfinite(value):
        return value
    scale = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    return math.floor(value / scale) * scale


def _round_up(value: float, digits: int = 2) -> float:
    if value <= 0 or not math.isfinite(value):
        return value
    scale = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    return math.ceil(value / scale - 1e-9) * scale


def _samples_down(value_s: float, ts: float) -> float:
    return math.floor(value_s / ts + 1e-9) * ts


def _samples_up(value_s: float, ts: float) -> float:
    return math.ceil(value_s / ts - 1e-9) * ts


# --------------------------------------------------------------------------------------------------- the runs


def measure_runs(params: PowertrainParams, spec: DesignSpec, scenarios: tuple[str, ...] = SCENARIOS) -> CarRuns:
    """Simulate the car's own scenarios (noise-free) and measure what the spec must bound.

    The unknown load rate is measured as ``verify`` measures it (:func:`load_rate_residuals` on the observer
    model's load row of the true mode, at the samples, steps with a plant switch left out), with the brake input
    ``T_hb = brake_gain p_FW`` of the true pressure; the pressure noise the runtime sees adds at most
    ``|b_T_hb| brake_gain (noise_sigmas std + quantum / 2)``, taken from the parameter file's sensors.
    """
    from hybridcert.certificates.verification.verify import envelope_measurements, load_rate_residuals
    from hybridcert.models.plant import build_plant
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.models.sensors import sample_indices
    from hybridcert.models.simulate import simulate

    plant = build_plant(params)
    models = mode_models(params, "observer", tyre_speed_m_s=spec.tyre_speed_m_s)
    first = models[Mode.POSITIVE_CONTACT]
    i_load = first.state_names.index("T_load_N_m")
    i_hb = first.input_names.index("T_hb_N_m") if "T_hb_N_m" in first.input_names else 1
    rows = {m.label: (np.asarray(models[m].A)[i_load], np.asarray(models[m].B)[i_load]) for m in models}
    d0 = float(load_rate_offset(params, spec.tyre_speed_m_s))
    brake_gain = plant.constants.brake_gain
    s = params.sensors
    p_noise = spec.noise_sigmas * s.p_FW_noise_std_Pa + 0.5 * s.p_FW_quantum_Pa
    brake_noise = max(abs(float(b[i_hb])) for _, b in rows.values()) * brake_gain * p_noise
    envelope: dict[str, tuple[float, str]] = {}
    load_rate = (0.0, scenarios[0])
    stay = (math.inf, "")
    traverse: dict[str, tuple[float, ...]] = {}
    for name in scenarios:
        scenario = get_scenario(name)
        result = simulate(plant, scenario)
        for key, value in envelope_measurements(result, params).items():
            if key not in envelope or value > envelope[key][0]:
                envelope[key] = (value, name)
        idx = sample_indices(result, spec.sample_time_s)
        t = result.t_s[idx]
        x = np.column_stack([result.state("T_m")[idx], result.state("omega_m")[idx], result.state("omega_w")[idx],
                             result.signal("T_hs")[idx], result.signal("T_load")[idx]])
        order = [("T_m_N_m", 0), ("omega_m_rad_s", 1), ("omega_w_rad_s", 2), ("T_hs_N_m", 3), ("T_load_N_m", 4)]
        x = x[:, [dict(order)[n] for n in first.state_names]]
        u = np.column_stack([result.w[idx, 0], brake_gain * result.state("p_FW")[idx]])
        run = SimpleNamespace(x_true=x, u=u, t_s=t,
                              mode_true=np.array([Mode(int(m)).label for m in result.mode[idx]], dtype=object),
                              switch_times_s=tuple(sw.time_s for sw in result.switches))
        d = load_rate_residuals(run, rows, d0, i_load, spec.sample_time_s)
        if np.any(np.isfinite(d)) and float(np.nanmax(d)) > load_rate[0]:
            load_rate = (float(np.nanmax(d)), name)
        times = [sw.time_s for sw in result.switches]
        gaps = np.diff(times)
        if gaps.size and float(gaps.min()) < stay[0]:
            stay = (float(gaps.min()), name)
        traverse[name] = tuple(b - a for a, b, m in result.mode_timeline() if contact_side(m) == 0 and a > 0.0
                               and b < result.t_s[-1])
    return CarRuns(envelope=envelope, load_rate_N_m_per_s=load_rate, brake_noise_load_rate_N_m_per_s=brake_noise,
                   shortest_stay_s=stay, traverse_s=traverse)


# --------------------------------------------------------------------------------------------------- the levers


def shortest_certified_delay(params: PowertrainParams, spec: DesignSpec) -> float:
    """The shortest Delta Prop. 1 certifies on every generator, both time families (it does not depend on Delta,
    D or lambda_req: the detection gains and the bound's Z0 come from the envelope, the noise and the load rate)."""
    modes, scaling, _ = dz.scaled_modes(params, spec)
    worst = 0.0
    for t in dz.TIMES:
        for d in dz.design_detection(params, spec, modes, scaling, t).values():
            worst = max(worst, float(d.shortest_delay_s))
    return worst


def first_design_rhos(params: PowertrainParams, spec: DesignSpec, time: str = "discrete") -> list[float]:
    """The per-cycle contraction rho of each candidate gain family that the estimation design tries first (for
    ``kalman`` in discrete time: with the tyre-load schedule if the spec has one; else the Kalman gains; for
    ``least_gain``: the least gain at the design rate; in continuous time also the fastest rate, which that family
    falls back to without a note), decoupled and not. rho does not depend on lambda_req."""
    from hybridcert.synthesis.errors import SynthesisError

    modes, scaling, _ = dz.scaled_modes(params, spec)
    kalman = spec.estimation_method == "kalman" and time == "discrete"
    scheduled = kalman and spec.kalman is not None and spec.kalman.loaded is not None
    rhos = []
    # the continuous family (never run) falls back to the fastest rate without a note: both count there
    for fastest in ((True,) if kalman else (False,) if time == "discrete" else (False, True)):
        for decouple in (True, False):
            try:
                family = dz.design_estimation_gains(params, spec, modes, scaling, time, decouple, fastest,
                                                    kalman=kalman, load_schedule=scheduled)
                rhos.append(float(dz.certify_dwell_time(params, spec, modes, scaling, family).rho))
            except SynthesisError:
                continue
    return rhos


def rate_bound(params: PowertrainParams, spec: DesignSpec) -> float:
    """``lambda_max = -ln(min rho) / D`` over the first design's candidates, both families' binding one (the
    continuous family's least-gain design at ``estimation_rate_per_s`` too); 0 if none contracts."""
    bounds = []
    for t in dz.TIMES:
        rhos = [r for r in first_design_rhos(params, spec, t) if 0.0 < r < 1.0]
        bounds.append(-math.log(min(rhos)) / spec.min_dwell_s if rhos else 0.0)
    return min(bounds)


def certifies_as_asked(result: Any) -> bool:
    """No failure, no record that does not hold, and no note (the asked estimation design is the one used)."""
    if result.failures or result.gains is None:
        return False
    if any(not c.holds for c in result.gains.certificates):
        return False
    return not any(result.gains.estimation[t].note for t in result.gains.estimation)


# --------------------------------------------------------------------------------------------------- derivation


def _given(partial: dict[str, Any], *keys: str) -> Any:
    node: Any = partial
    for k in keys:
        if not isinstance(node, dict) or k not in node:
            return None
        node = node[k]
    return node


ENVELOPE_UNITS = {"T_m_N_m": "N m", "omega_m_rad_s": "rad/s", "twist_rate_rad_s": "rad/s", "T_hs_N_m": "N m",
                  "T_load_N_m": "N m", "T_m_ref_N_m": "N m", "T_hb_N_m": "N m", "T_hs_jump_N_m": "N m",
                  "T_m_lag_N_m": "N m", "motor_acceleration_rad_s2": "rad/s^2", "wheel_acceleration_rad_s2": "rad/s^2",
                  "T_m_ref_rate_N_m_per_s": "N m/s", "p_FW_rate_Pa_per_s": "Pa/s"}


def derive_spec(params: PowertrainParams, given: dict[str, Any] | None = None, *, given_source: str = "--spec",
                confirm: bool = True, files: dict[str, Any] | None = None) -> DerivedSpec:
    """The spec of this car: derived keys (module doc) unless ``given`` (a partial spec mapping) sets them.

    Parameters
    ----------
    params
        The car.
    given
        A partial spec (``--spec`` and the command-line options, merged): every key it sets is used as given, and
        the later derivations use it (a given envelope shapes the certified Delta).
    given_source
        How the table names a given value.
    files
        ``params_file`` and ``spec_file`` for the confirming synthesis's provenance.
    confirm
        Run the synthesis at the derived rate (and bisect below it if that does not certify as asked); the result
        is kept in :attr:`DerivedSpec.synthesis`.

    Raises
    ------
    SpecError
        The given keys are not a valid spec, or the car's stays leave no Delta below D that Prop. 1 certifies.
    """
    given = dict(given or {})
    base = deep_merge(default_spec().to_dict(), given, given_source, SpecError)
    spec0 = spec_from_mapping(base, given_source)
    ts = spec0.sample_time_s
    runs = measure_runs(params, spec0)
    choices: list[Choice] = []
    data = dict(base)
    env = dict(data["envelope"])
    for key, unit in ENVELOPE_UNITS.items():
        if _given(given, "envelope", key) is not None:
            choices.append(Choice(f"envelope.{key}", float(env[key]), unit, given_source, "as given"))
            continue
        measured, where = runs.envelope[key]
        value = max(_round_up(ENVELOPE_MARGIN * measured, 3), ENVELOPE_FLOOR[key])
        env[key] = value
        choices.append(Choice(f"envelope.{key}", value, unit, f"max {measured:.4g} ({where})",
                              f"x {ENVELOPE_MARGIN:g}" if value > ENVELOPE_FLOOR[key] else "floor"))
    data["envelope"] = env
    if given.get("load_rate_bound_N_m_per_s") is None:
        measured, where = runs.load_rate_N_m_per_s
        noise = runs.brake_noise_load_rate_N_m_per_s
        value = _round_up(LOAD_RATE_MARGIN * (measured + noise), 3)
        data["load_rate_bound_N_m_per_s"] = value
        choices.append(Choice("load_rate_bound_N_m_per_s", value, "N m/s",
                              f"max |d| {measured:.4g} ({where}) + brake noise {noise:.4g}", f"x {LOAD_RATE_MARGIN:g}"))
    else:
        choices.append(Choice("load_rate_bound_N_m_per_s", float(data["load_rate_bound_N_m_per_s"]), "N m/s",
                              given_source, "as given"))
    stay, stay_where = runs.shortest_stay_s
    if given.get("min_dwell_s") is None:
        if math.isfinite(stay):
            dwell = max(2 * ts, _samples_down(stay / DWELL_MARGIN, ts))
            choices.append(Choice("min_dwell_s", dwell, "s", f"shortest stay {stay * 1e3:.4g} ms ({stay_where})",
                                  f"/ {DWELL_MARGIN:g}, whole samples"))
        else:
            dwell = spec0.min_dwell_s
            choices.append(Choice("min_dwell_s", dwell, "s", "default spec (no run has two transitions)", "-"))
        data["min_dwell_s"] = dwell
    else:
        dwell = float(data["min_dwell_s"])
        choices.append(Choice("min_dwell_s", dwell, "s", given_source, "as given"))
    if given.get("detection_delay_s") is None:  # provisional (Prop. 1's shortest Delta does not depend on it)
        data["detection_delay_s"] = _samples_down(dwell / 2.0, ts) if dwell >= 2 * ts else 0.5 * dwell
    spec1 = spec_from_mapping(data, given_source)
    shortest = shortest_certified_delay(params, spec1)
    if given.get("detection_delay_s") is None:
        low = _samples_up(DELAY_MARGIN * shortest, ts)
        if (math.isfinite(shortest) and low >= dwell and given.get("min_dwell_s") is None
                and math.isfinite(stay)):
            widened = _samples_down(stay / DWELL_MARGIN_MIN, ts)
            if widened > low:
                dwell = max(widened if widened < 2 * low else 2 * low, low + ts)
                data["min_dwell_s"] = dwell
                choices[-1] = Choice("min_dwell_s", dwell, "s", f"shortest stay {stay * 1e3:.4g} ms ({stay_where})",
                                     f"/ {stay / dwell:.3g} (/ {DWELL_MARGIN:g} leaves no certified Delta below "
                                     f"D; at most / {DWELL_MARGIN_MIN:g})")
        delta = max(low, _samples_down(dwell / 2.0, ts), ts)
        if not math.isfinite(shortest) or delta >= dwell:
            raise SpecError(
                f"{given_source}: no detection_delay_s fits this car: Prop. 1 certifies Delta >= "
                f"{shortest * 1e3:.3g} ms (x {DELAY_MARGIN:g} = {low * 1e3:.3g} ms) but min_dwell_s = "
                f"{dwell * 1e3:.3g} ms (the shortest stay {stay * 1e3:.4g} ms / {DWELL_MARGIN:g}); min_dwell_s >= "
                f"{(low + ts) * 1e3:.3g} ms or a smaller envelope makes it feasible")
        data["detection_delay_s"] = delta
        choices.append(Choice("detection_delay_s", delta, "s",
                              f"D / 2; certified >= {shortest * 1e3:.3g} ms", f"certified x {DELAY_MARGIN:g} = "
                              f"{low * 1e3:.3g} ms <= Delta < D"))
    else:
        choices.append(Choice("detection_delay_s", float(data["detection_delay_s"]), "s", given_source,
                              f"certified >= {shortest * 1e3:.3g} ms"))
    spec2 = spec_from_mapping(data, given_source)
    lam_max = rate_bound(params, spec2)
    if given.get("convergence_rate_per_s") is None:
        data, lam_max, tier_choices = _estimation_tier(params, data, given, lam_max, given_source)
        choices += tier_choices
        spec2 = spec_from_mapping(data, given_source)
    calls = 0
    result = None
    if given.get("convergence_rate_per_s") is None:
        lam = _round_down(RATE_MARGIN * lam_max, 3) if lam_max > 0 else spec2.convergence_rate_per_s
        data["convergence_rate_per_s"] = lam
        source = (f"-ln(min rho) / D = {lam_max:.4g} 1/s (rho of the asked {spec2.estimation_method} design, "
                  f"stays of D = {dwell * 1e3:.3g} ms)")
        margin = f"x {RATE_MARGIN:g}, 3 digits down"
        if confirm:
            lam, result, calls = _confirm_rate(params, data, lam, given_source, files or {})
            data["convergence_rate_per_s"] = lam
            if calls > 1:
                margin += f"; bisected ({calls} syntheses)"
        choices.append(Choice("convergence_rate_per_s", lam, "1/s", source, margin))
    else:
        choices.append(Choice("convergence_rate_per_s", float(data["convergence_rate_per_s"]), "1/s", given_source,
                              f"certifies up to {lam_max:.4g}"))
        if confirm:
            result = _synthesize(params, data, given_source, files or {})
            calls = 1
    spec = spec_from_mapping(data, given_source)
    return DerivedSpec(spec=spec, choices=tuple(choices), runs=runs, shortest_certified_delay_s=shortest,
                       rate_bound_per_s=lam_max, synthesis=result, synthesis_calls=calls)


def _estimation_tier(params: PowertrainParams, data: dict[str, Any], given: dict[str, Any], lam_max: float,
                     source: str) -> tuple[dict[str, Any], float, list[Choice]]:
    """The estimation design whose rate keeps lambda_max D >= :data:`MIN_LAMBDA_D`: the asked one, else (unless the
    spec gives them) the Kalman gains without the tyre-load schedule, else the least-gain LMI design; if none does,
    the one with the highest lambda_max."""
    dwell = float(data["min_dwell_s"])
    tiers: list[tuple[str, dict[str, Any]]] = []
    kalman_given = given.get("kalman") is not None or given.get("estimation_method") is not None
    if not kalman_given and data.get("estimation_method") == "kalman" and (data.get("kalman") or {}).get("loaded"):
        tiers.append(("kalman.loaded", deep_merge(data, {"kalman": {"loaded": None}}, source, SpecError)))
    if given.get("estimation_method") is None and data.get("estimation_method") != "least_gain":
        tiers.append(("estimation_method", dict(data, estimation_method="least_gain")))
    if lam_max * dwell >= MIN_LAMBDA_D or not tiers:
        return data, lam_max, []
    best = (lam_max, data, [])
    out: list[Choice] = []
    for key, trial in tiers:
        lam = rate_bound(params, spec_from_mapping(trial, source))
        value = 0.0 if key == "kalman.loaded" else 1.0
        why = (f"the asked design reaches lambda_max D = {best[0] * dwell:.3g} < {MIN_LAMBDA_D:g}; this one "
               f"{lam * dwell:.3g}")
        out.append(Choice(key, value, "off" if key == "kalman.loaded" else "least_gain", why, "-"))
        if lam > best[0]:
            best = (lam, trial, list(out))
        if lam * dwell >= MIN_LAMBDA_D:
            return trial, lam, list(out)
    return best[1], best[0], best[2]


def _synthesize(params: PowertrainParams, data: dict[str, Any], source: str, files: dict[str, Any] | None = None
                ) -> Any:
    from hybridcert.observer.gainfile import GainFileError
    from hybridcert.synthesis.gainfile import synthesize

    try:
        return synthesize(params, spec_from_mapping(data, source), **(files or {}))
    except GainFileError as err:  # a design that does not contract writes a non-finite bound: not certified
        return SimpleNamespace(failures=(str(err),), gains=None)


def _confirm_rate(params: PowertrainParams, data: dict[str, Any], lam: float, source: str, files: dict[str, Any]
                  ) -> tuple[float, Any, int]:
    """Synthesize at ``lam``; if it does not certify as asked, bisect on (0, lam) (at most
    :data:`MAX_BISECTION_CALLS` more syntheses) and keep the highest rate that does."""
    trial = dict(data, convergence_rate_per_s=lam)
    result = _synthesize(params, trial, source, files)
    calls = 1
    if certifies_as_asked(result):
        return lam, result, calls
    lo, hi, best = 0.0, lam, None
    for _ in range(MAX_BISECTION_CALLS):
        mid = _round_down(0.5 * (lo + hi), 3) if lo > 0 else _round_down(0.5 * hi, 3)
        res = _synthesize(params, dict(data, convergence_rate_per_s=mid), source, files)
        calls += 1
        if certifies_as_asked(res):
            lo, best = mid, (mid, res)
        else:
            hi = mid
    if best is None:
        return lam, result, calls
    return best[0], best[1], calls


# --------------------------------------------------------------------------------------------------- infeasible


def nearest_feasible(params: PowertrainParams, spec: DesignSpec, result: Any) -> list[str]:
    """For a spec that does not certify as asked: the nearest value of each lever that does, as numbers.

    - ``detection_delay_s >= X``: the shortest certified Delta, when a Prop. 1 record fails;
    - ``convergence_rate_per_s <= X``: the closed form of :func:`rate_bound` (rho does not depend on it);
    - ``kalman.loaded.T_load_process_noise <= X``: bisected (in log steps, 6 designs), when the load schedule was
      dropped;
    - ``min_dwell_s``: only when a D between D and 4 D certifies at the spec's rate (scanned), else it is not a
      lever and is not named.
    """
    out: list[str] = []
    shortest = shortest_certified_delay(params, spec)
    det_fail = any(f for f in result.failures if "Prop. 1" in f)
    if det_fail and math.isfinite(shortest):
        out.append(f"detection_delay_s >= {_samples_up(shortest, spec.sample_time_s) * 1e3:.3g} ms certifies "
                   "detection")
    if det_fail:
        return out
    lam = rate_bound(params, spec)
    if lam > 0 and lam < spec.convergence_rate_per_s:
        out.append(f"convergence_rate_per_s <= {_round_down(lam, 3):.4g} certifies")
    notes = [result.gains.estimation[t].note for t in result.gains.estimation]
    if any("tyre-load schedule" in n for n in notes) and spec.kalman is not None and spec.kalman.loaded is not None:
        q = _loaded_noise_bound(params, spec)
        if q is not None:
            out.append(f"kalman.loaded.T_load_process_noise <= {q:.3g} certifies the load schedule")
    data = spec.to_dict()
    for factor in (1.5, 2.0, 3.0, 4.0):
        trial = dict(data, min_dwell_s=_samples_down(factor * spec.min_dwell_s, spec.sample_time_s))
        trial_spec = spec_from_mapping(trial, "min_dwell_s scan")
        if rate_bound(params, trial_spec) >= spec.convergence_rate_per_s:
            out.append(f"min_dwell_s >= {trial['min_dwell_s'] * 1e3:.3g} ms certifies (if the car's stays are that "
                       "long)")
            break
    return out


def _loaded_noise_bound(params: PowertrainParams, spec: DesignSpec) -> float | None:
    """The largest ``kalman.loaded.T_load_process_noise`` whose scheduled design meets rho_required (bisection in
    log between the free-rolling intensity and the spec's)."""
    required = math.exp(-spec.convergence_rate_per_s * spec.min_dwell_s)
    data = spec.to_dict()
    lo = float(spec.kalman.process_noise.T_load_N_m)
    hi = float(spec.kalman.loaded.T_load_process_noise)

    def ok(q: float) -> bool:
        trial = deep_merge(data, {"kalman": {"loaded": {"T_load_process_noise": q}}}, "scan", SpecError)
        rhos = first_design_rhos(params, spec_from_mapping(trial, "scan"))
        return bool(rhos) and min(rhos) <= required

    if not ok(lo):
        return None
    for _ in range(6):
        mid = math.sqrt(lo * hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return _round_down(lo, 2)
