"""The Python API: what the command line does, as functions for a notebook or a script.

``hybridcert`` re-exports these lazily (``import hybridcert`` loads none of the heavy packages): :func:`load_params`
and :func:`load_spec` resolve a car and a design spec (a file, a partial mapping or a loaded object, plus
overrides); :func:`synthesize` designs and certifies the observer gains and returns a frozen :class:`Design`;
:func:`check` re-checks a gain file with numpy alone; :func:`verify` simulates a scenario on the nonlinear plant
and judges every certificate; :func:`report` renders the HTML report. Each imports what it needs when called:
:func:`check` never loads casadi or cvxpy, :func:`synthesize` loads cvxpy, :func:`verify` casadi.

Gains are numpy arrays in the scaled observer coordinates they are stored and certified in (``x = S_x x~``,
``y = S_y y~``; :attr:`Design.S_x`, :attr:`Design.S_y`); the gain file itself is the typed
:class:`hybridcert.observer.gainfile.GainDocument` (:meth:`Design.to_document`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from hybridcert.certificates.check import CheckResult
    from hybridcert.certificates.report import Report
    from hybridcert.certificates.verification.verify import VerificationResult, VerifyOptions
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.models.scenarios import Scenario
    from hybridcert.observer.gainfile import CertificateRecord, GainDocument
    from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
    from hybridcert.synthesis.spec import DesignSpec

__all__ = ["CheckReport", "Design", "ModeGains", "check", "load_params", "load_spec", "report", "synthesize",
           "verify"]

PathLike = str | os.PathLike
"""A file name: ``str`` or any ``os.PathLike`` (``pathlib.Path``)."""

TIMES = ("continuous", "discrete")


def _is_path(value: Any) -> bool:
    return isinstance(value, str | os.PathLike)


# ---------------------------------------------------------------------------------------------------------------
# inputs


def load_params(source: PathLike | Mapping[str, Any] | PowertrainParams | None = None,
                overrides: Mapping[str, Any] | None = None) -> PowertrainParams:
    """Resolve a car: the bundled default EV powertrain, merged with a partial parameter file or mapping.

    Parameters
    ----------
    source : str, os.PathLike, Mapping, PowertrainParams or None, default None
        A parameter file (YAML, or JSON by suffix; partial files are merged onto the defaults key by key), a
        partial mapping of the same form (e.g. ``{"driveline": {"backlash_half_gap_rad": 0.03}}``), a resolved
        :class:`~hybridcert.models.parameters.PowertrainParams`, or None for the defaults. Every key carries its
        unit (``hybridcert model --schema`` prints them all).
    overrides : Mapping, optional
        A further partial mapping merged on top of ``source``.

    Returns
    -------
    PowertrainParams
        The validated, frozen parameter set.

    Raises
    ------
    ParameterError
        One line naming the file (or ``parameters``/``overrides``) and the field: an unknown key, a value out of
        range, a file that is missing or not YAML.
    """
    from hybridcert.models import parameters as pm

    if source is None or _is_path(source):
        params = pm.load_params(source)
    elif isinstance(source, pm.PowertrainParams):
        params = source
    elif isinstance(source, Mapping):
        params = pm.default_params().with_overrides(dict(source), source="parameters")
    else:
        raise pm.ParameterError(f"parameters: expected a file name, a mapping or PowertrainParams, got "
                                f"{type(source).__name__}")
    if overrides:
        params = params.with_overrides(dict(overrides), source="overrides")
    return params


def _spec_from_mapping(mapping: Mapping[str, Any], label: str) -> DesignSpec:
    from hybridcert.synthesis import spec as sp

    try:
        return sp.load_spec(None, **dict(mapping))
    except sp.SpecError as err:  # load_spec names its keyword overrides "command line"
        message = str(err)
        if message.startswith("command line"):
            message = label + message[len("command line"):]
        raise sp.SpecError(message) from None


def load_spec(source: PathLike | Mapping[str, Any] | DesignSpec | None = None,
              overrides: Mapping[str, Any] | None = None) -> DesignSpec:
    """Resolve a design spec: the defaults, merged with a partial spec file or mapping.

    Parameters
    ----------
    source : str, os.PathLike, Mapping, DesignSpec or None, default None
        A spec file (YAML; partial, merged onto the defaults key by key), a partial mapping of the same form
        (e.g. ``{"detection_delay_s": 0.012}``; a top-level None keeps the default), a
        :class:`~hybridcert.synthesis.spec.DesignSpec`, or None for the defaults (docs/calibration.md says why
        each default is what it is). Units are in the key names.
    overrides : Mapping, optional
        A further partial mapping merged on top of ``source``.

    Returns
    -------
    DesignSpec
        The validated, frozen spec.

    Raises
    ------
    SpecError
        One line naming the file (or ``spec``/``spec overrides``) and the field; also when ``min_dwell_s`` does
        not exceed ``detection_delay_s``.
    """
    from hybridcert.base import deep_merge
    from hybridcert.synthesis import spec as sp

    if source is None or _is_path(source):
        spec = sp.load_spec(source)
    elif isinstance(source, sp.DesignSpec):
        spec = source
    elif isinstance(source, Mapping):
        spec = _spec_from_mapping(source, "spec")
    else:
        raise sp.SpecError(f"spec: expected a file name, a mapping or DesignSpec, got {type(source).__name__}")
    if overrides:
        merged = deep_merge(spec.to_dict(), dict(overrides), "spec overrides", sp.SpecError)
        spec = _spec_from_mapping(merged, "spec overrides")
    return spec


# ---------------------------------------------------------------------------------------------------------------
# the design


def _frozen(value: Any) -> np.ndarray:
    arr = np.array(value, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ModeGains:
    """One mode's gains of one time family, as stored in the gain file (scaled observer coordinates).

    The deviation generator of the mode runs on its observable subspace, ``z+ = A_o z + B_o u + L (y~ - C_o z)``
    with ``e = W z``; the continuous-state observer on the whole scaled state, ``x~+ = A x~ + B u + G (y~ - C x~)``
    (continuous family: the same with derivatives). Arrays are read-only.

    Attributes
    ----------
    label : str
        The mode: ``negative_contact``, ``traverse`` or ``positive_contact``.
    time : {"continuous", "discrete"}
        The family (the runtime observer runs the discrete one).
    W : (n, n_o) numpy.ndarray
        Orthonormal basis of the mode's observable subspace in the scaled state.
    A_o, C_o : numpy.ndarray
        The generator's model on that subspace, (n_o, n_o) and (p, n_o) (continuous family [1/s]; discrete per
        sample).
    L : (n_o, p) numpy.ndarray
        The detection gain (the deviation generator's).
    P_detection : (n_o, n_o) numpy.ndarray
        Its Lyapunov matrix.
    detection_rate_per_s : float
        The decay rate P_detection certifies [1/s]: beta, or ``-ln(r) / T_s`` for the discrete family.
    detection_contraction : float or None
        Discrete family: the certified contraction r per sample (dimensionless); None for the continuous family.
    sigma : float
        The certified residual threshold (scaled output units, dimensionless).
    shortest_certified_delay_s : float
        The shortest detection delay the generator's certificate supports [s].
    A, C : numpy.ndarray
        The estimator's model on the whole scaled state, (n, n) and (p, n).
    G : (n, p) numpy.ndarray
        The estimation gain (the continuous-state observer's steady gain).
    P_estimation : (n, n) numpy.ndarray
        The Lyapunov matrix common to every mode's estimator.
    estimation_rate_per_s : float
        The decay rate P_estimation certifies [1/s] (discrete family: ``-ln(r) / T_s``).
    estimation_contraction : float or None
        Discrete family: the certified contraction r per sample; None for the continuous family.
    G_entry : tuple of numpy.ndarray
        The entry gain schedule after an identified switch, one (n, p) gain per sample (empty without one).
    G_loaded : (n, p) numpy.ndarray or None
        The steady gain under tyre load (None: G at every load).
    """

    label: str
    time: str
    W: np.ndarray
    A_o: np.ndarray
    C_o: np.ndarray
    L: np.ndarray
    P_detection: np.ndarray
    detection_rate_per_s: float
    detection_contraction: float | None
    sigma: float
    shortest_certified_delay_s: float
    A: np.ndarray
    C: np.ndarray
    G: np.ndarray
    P_estimation: np.ndarray
    estimation_rate_per_s: float
    estimation_contraction: float | None
    G_entry: tuple[np.ndarray, ...]
    G_loaded: np.ndarray | None


def _rate(record: Any, time: str, sample_time_s: float) -> tuple[float, float | None]:
    """(rate [1/s], contraction or None) of a stored family."""
    if time == "continuous":
        return float(record.rate_per_s), None
    r = float(record.contraction)
    return (-math.log(r) / sample_time_s if r > 0 else math.inf), r


def _mode_gains(document: GainDocument, label: str, time: str) -> ModeGains:
    mode = document.modes[label]
    det, est, summary = mode.detection(time), mode.estimation(time), document.estimation[time]
    Ts = float(document.sample_time_s)
    det_rate, det_r = _rate(det, time, Ts)
    est_rate, est_r = _rate(summary, time, Ts)
    return ModeGains(
        label=label, time=time, W=_frozen(mode.W), A_o=_frozen(det.A), C_o=_frozen(det.C), L=_frozen(det.L),
        P_detection=_frozen(det.P), detection_rate_per_s=det_rate, detection_contraction=det_r,
        sigma=float(det.sigma), shortest_certified_delay_s=float(det.shortest_certified_delay_s),
        A=_frozen(est.A), C=_frozen(est.C), G=_frozen(est.G), P_estimation=_frozen(summary.P),
        estimation_rate_per_s=est_rate, estimation_contraction=est_r,
        G_entry=tuple(_frozen(G) for G in est.entry_gains),
        G_loaded=None if est.G_loaded is None else _frozen(est.G_loaded),
    )


@dataclass(frozen=True, eq=False)
class Design:
    """A certified observer design: the gain file of one synthesis, read as numpy arrays.

    Made by :func:`synthesize`, or from a gain file by :meth:`read` / :meth:`from_document`. Nothing in it can be
    changed; :meth:`to_document` gives the gain file, :meth:`write` writes it, :meth:`observer` builds the runtime
    observer that runs it.

    Attributes
    ----------
    modes : Mapping of str to ModeGains
        The discrete-time family (the one the runtime observer runs), by mode label: ``modes["traverse"].L``.
    modes_continuous : Mapping of str to ModeGains
        The continuous-time family, by mode label.
    certificates : tuple of CertificateRecord
        The certificate records (``id``, ``kind``, ``lhs``, ``rhs``, ``margin``, ``holds``, and the ``data`` to
        re-check them), as stored.
    failures : tuple of str
        One explanation per inequality that did not hold (empty for a certified design).
    wall_time_s : float or None
        The synthesis's wall time [s] (None for a design read from a file).
    document : GainDocument
        The typed gain file itself.
    warnings : tuple of str
        What the written file lacks although every inequality holds (a T_hs band the synthesis could not
        certify), one line each as ``hybridcert synthesize`` prints them on stderr; empty for a design read from a
        file.
    """

    modes: Mapping[str, ModeGains]
    modes_continuous: Mapping[str, ModeGains]
    certificates: tuple[CertificateRecord, ...]
    failures: tuple[str, ...]
    wall_time_s: float | None
    document: GainDocument = field(repr=False)
    warnings: tuple[str, ...] = ()

    @classmethod
    def from_document(cls, document: GainDocument | Mapping[str, Any], *, failures: Sequence[str] = (),
                      wall_time_s: float | None = None, warnings: Sequence[str] = ()) -> Design:
        """The design of a gain document.

        Parameters
        ----------
        document : GainDocument or Mapping
            A typed gain file or its plain mapping (as read from YAML; validated by the schema).
        failures : sequence of str, default ()
            The synthesis's failure explanations, if any.
        wall_time_s : float, optional
            The synthesis's wall time [s].
        warnings : sequence of str, default ()
            The synthesis's warnings, if any.

        Returns
        -------
        Design

        Raises
        ------
        GainFileError
            The mapping is not a valid gain file (one line naming the field).
        """
        from hybridcert.observer.gainfile import MODE_LABELS, as_gain_document

        doc = as_gain_document(document, getattr(document, "source", "gain document"))
        families = {t: MappingProxyType({label: _mode_gains(doc, label, t) for label in MODE_LABELS})
                    for t in TIMES}
        return cls(modes=families["discrete"], modes_continuous=families["continuous"],
                   certificates=tuple(doc.certificates), failures=tuple(failures),
                   wall_time_s=None if wall_time_s is None else float(wall_time_s), document=doc,
                   warnings=tuple(warnings))

    @classmethod
    def read(cls, path: PathLike) -> Design:
        """The design stored in a gain file.

        Parameters
        ----------
        path : str or os.PathLike
            A gain file written by :meth:`write` or ``hybridcert synthesize``.

        Returns
        -------
        Design

        Raises
        ------
        GainFileError
            The file is missing, not YAML, of an older schema, or malformed (one line naming the field).
        """
        from hybridcert.observer.gainfile import read_gain_document

        return cls.from_document(read_gain_document(path))

    @property
    def certified(self) -> bool:
        """True when no inequality failed and every stored record holds."""
        return not self.failures and all(r.holds for r in self.certificates)

    @property
    def sample_time_s(self) -> float:
        """The observer's sample time T_s [s]."""
        return float(self.document.sample_time_s)

    @property
    def state_names(self) -> tuple[str, ...]:
        """The observer states, units in the names (``T_m_N_m, omega_m_rad_s, omega_w_rad_s, T_hs_N_m, ...``)."""
        return tuple(self.document.state_names)

    @property
    def output_names(self) -> tuple[str, ...]:
        """The measured outputs, units in the names."""
        return tuple(self.document.output_names)

    @property
    def S_x(self) -> np.ndarray:
        """The diagonal state scaling (n, n): physical ``x = S_x x~`` (each state's unit per scaled unit)."""
        return np.array(self.document.S_x, dtype=float)

    @property
    def S_y(self) -> np.ndarray:
        """The diagonal output scaling (p, p): physical ``y = S_y y~``."""
        return np.array(self.document.S_y, dtype=float)

    def to_document(self) -> GainDocument:
        """The gain file.

        Returns
        -------
        GainDocument
            The typed document (:mod:`hybridcert.observer.gainfile`); ``.to_dict()`` gives the plain mapping that
            the YAML file holds.
        """
        return self.document

    def write(self, path: PathLike) -> Path:
        """Write the gain file (YAML) atomically: a temporary name in the same folder, then a rename.

        Parameters
        ----------
        path : str or os.PathLike
            The file to write (``hybridcert check``, ``verify``, ``replay`` and ``report`` read it).

        Returns
        -------
        pathlib.Path
            ``path``.

        Raises
        ------
        SynthesisError
            The design is not certified (:attr:`failures` is not empty): a gain file is never written then.
        """
        from hybridcert.observer.gainfile import write_gain_document
        from hybridcert.synthesis.errors import SynthesisError

        if self.failures:
            raise SynthesisError("spec infeasible, no gain file written: " + " | ".join(self.failures))
        write_gain_document(path, self.document)
        return Path(path)

    def observer(self, options: ObserverOptions | None = None) -> HybridStateObserver:
        """A fresh runtime observer running this design (numpy only).

        Parameters
        ----------
        options : ObserverOptions, optional
            Runtime settings (default :class:`~hybridcert.observer.runtime.ObserverOptions`); none of them changes
            a certified quantity.

        Returns
        -------
        HybridStateObserver
            Feed it a log with ``run(columns)`` or sample by sample with ``step(...)``.
        """
        from hybridcert.observer.runtime import HybridStateObserver

        return HybridStateObserver(self.document, options)


def synthesize(params: PathLike | Mapping[str, Any] | PowertrainParams | None = None,
               spec: PathLike | Mapping[str, Any] | DesignSpec | None = None, *, strict: bool = True) -> Design:
    """Design and certify the observer gains of a car: ``hybridcert synthesize`` as a function.

    Designs the detection gains (one deviation generator per mode) and the estimation gains (the switched
    continuous-state observer) in continuous and discrete time with the LMIs of :mod:`hybridcert.synthesis.lmi`
    (cvxpy + Clarabel), re-checks every inequality in numpy and assembles the certificate records.

    Parameters
    ----------
    params : str, os.PathLike, Mapping, PowertrainParams or None, default None
        The car, as for :func:`load_params` (a file is recorded, with its hash, in the gain file's provenance).
    spec : str, os.PathLike, Mapping, DesignSpec or None, default None
        The design spec, as for :func:`load_spec`.
    strict : bool, default True
        Raise :class:`SynthesisError` when an inequality fails; False returns the uncertified design with its
        :attr:`Design.failures` for inspection (:meth:`Design.write` still refuses it).

    Returns
    -------
    Design
        The gains, the certificate records and the gain file.

    Raises
    ------
    SynthesisError
        The spec is infeasible (which inequality, by how much, and what would make it feasible), or no gain pair
        contracts at all.
    ParameterError, SpecError
        Bad parameters or spec (one line naming the field).
    """
    from hybridcert.synthesis.errors import SynthesisError
    from hybridcert.synthesis.gainfile import synthesize as run_synthesis

    params_file = Path(params) if params is not None and _is_path(params) else None
    spec_file = Path(spec) if spec is not None and _is_path(spec) else None
    resolved_params = load_params(params)
    resolved_spec = load_spec(spec)
    result = run_synthesis(resolved_params, resolved_spec, params_file=params_file, spec_file=spec_file)
    if result.failures and strict:
        raise SynthesisError("spec infeasible: " + " | ".join(result.failures))
    return Design.from_document(result.gains, failures=result.failures, wall_time_s=result.wall_time_s,
                                warnings=result.warnings)


# ---------------------------------------------------------------------------------------------------------------
# check, verify, report


def _gain_document(gain_file: PathLike | Design | GainDocument | Mapping[str, Any]) -> GainDocument:
    from hybridcert.observer.gainfile import as_gain_document, read_gain_document

    if isinstance(gain_file, Design):
        return gain_file.document
    if _is_path(gain_file):
        return read_gain_document(gain_file)
    return as_gain_document(gain_file, "gain document")


def _gain_name(gain_file: Any, document: GainDocument) -> str:
    return str(gain_file) if _is_path(gain_file) else str(getattr(document, "source", "") or "gain document")


@dataclass(frozen=True, eq=False)
class CheckReport:
    """The independent re-check of a gain file (:func:`check`): one row per model check and per record.

    Attributes
    ----------
    results : tuple of CheckResult
        Every row: ``id``, ``kind``, ``time``, ``mode``, the recomputed ``lhs`` and ``rhs``, ``margin``,
        ``holds`` and a ``note`` saying what was compared.
    """

    results: tuple[CheckResult, ...]

    @property
    def ok(self) -> bool:
        """True when every row holds."""
        return all(r.holds for r in self.results)

    @property
    def failures(self) -> tuple[CheckResult, ...]:
        """The rows that do not hold."""
        return tuple(r for r in self.results if not r.holds)

    def to_dict(self) -> dict[str, Any]:
        """The rows as plain data (what ``hybridcert check --json`` prints).

        Returns
        -------
        dict
            ``all_hold`` and ``results`` (one mapping per row).
        """
        return {"all_hold": self.ok, "results": [r.to_dict() for r in self.results]}


def check(gain_file: PathLike | Design | GainDocument | Mapping[str, Any],
          params: PathLike | Mapping[str, Any] | PowertrainParams | None = None) -> CheckReport:
    """Re-check every certificate of a gain file from its stored matrices, with numpy alone.

    ``hybridcert check`` as a function: the stored models against the closed form of the parameters, the sampled
    models against the zero-order hold of the continuous ones, and every record's inequality recomputed (its
    stored ``lhs``/``holds`` are never trusted); a record whose matrices are not the file's models fails. No
    solver, casadi or cvxpy is loaded.

    Parameters
    ----------
    gain_file : str, os.PathLike, Design, GainDocument or Mapping
        A gain file, a design, or a loaded gain document (typed or its plain mapping).
    params : str, os.PathLike, Mapping, PowertrainParams or None, default None
        Check the stored models against this car (as for :func:`load_params`) instead of the parameters stored
        in the gain file.

    Returns
    -------
    CheckReport
        ``.ok``, ``.failures`` and every row in ``.results``.

    Raises
    ------
    GainFileError
        The gain file is missing or malformed (one line naming the field).
    ParameterError
        Bad ``params``.
    """
    from hybridcert.certificates.check import check_gain_file

    document = _gain_document(gain_file)
    override = None if params is None else load_params(params).to_dict()
    return CheckReport(tuple(check_gain_file(document, override)))


def _stored_params(document: GainDocument) -> PowertrainParams:
    from hybridcert.models.parameters import load_params as load_default

    return load_default().with_overrides(document.parameters.to_dict(), source="gain file: parameters")


def verify(gain_file: PathLike | Design | GainDocument | Mapping[str, Any], scenario: str | Scenario, *,
           params: PathLike | Mapping[str, Any] | PowertrainParams | None = None, noise: bool = True, seed: int = 0,
           duration_s: float | None = None, settings: Mapping[str, float] | None = None, settle_s: float = 0.015,
           options: VerifyOptions | None = None, out: PathLike | None = None) -> VerificationResult:
    """Simulate a scenario on the nonlinear plant, run the gain file's observer on its sensors, and judge every
    certificate: ``hybridcert verify`` as a function.

    Parameters
    ----------
    gain_file : str, os.PathLike, Design, GainDocument or Mapping
        The gains to verify.
    scenario : str or Scenario
        A scenario name (``tip-out``, ``tip-in``, ``tip-in-out``, ``sine``) or a
        :class:`~hybridcert.models.scenarios.Scenario`.
    params : str, os.PathLike, Mapping, PowertrainParams or None, default None
        The plant to simulate, as for :func:`load_params` (a mapping is merged onto the defaults); None: the gain
        file's own parameters.
    noise : bool, default True
        Sensor noise and quantisation on.
    seed : int, default 0
        Seed of the sensor noise (>= 0).
    duration_s : float, optional
        Simulated time [s] (default: the scenario's).
    settings : Mapping of str to float, optional
        Scenario settings to override by name (as ``--set key=value``), e.g. ``{"tip_in_time_s": 1.2}``; only with
        a scenario name.
    settle_s : float, default 0.015
        Window [s] after each true transition left out of the T_hs and theta_b error metrics.
    options : VerifyOptions, optional
        Further verifier settings (:class:`~hybridcert.certificates.verification.verify.VerifyOptions`).
    out : str or os.PathLike, optional
        A folder to write ``verification.json`` and ``estimates.csv`` to (what ``hybridcert report
        --verification`` reads).

    Returns
    -------
    VerificationResult
        ``.passed`` (no certificate violated), a verdict per certificate in ``.certificates``, ``.metrics`` and
        the sampled ``.series`` (``t_s``, ``T_hs_N_m``, ``T_hs_hat_N_m``, modes, residuals).

    Raises
    ------
    ScenarioError
        Unknown scenario or setting.
    GainFileError
        The gain file cannot be run.
    HybridcertInputError
        A number out of range, or the gain file's sample time differs from the plant's sensors.
    """
    from hybridcert.certificates.verification.verify import verify as run_verify
    from hybridcert.certificates.verification.verify import write_verification
    from hybridcert.models.errors import ScenarioError
    from hybridcert.models.scenarios import get_scenario

    document = _gain_document(gain_file)
    if isinstance(scenario, str):
        chosen = dict(settings or {})
        if duration_s is not None:
            chosen["duration_s"] = float(duration_s)
        resolved = get_scenario(scenario, **chosen)
    elif settings or duration_s is not None:
        raise ScenarioError("settings and duration_s apply to a scenario name, not to a Scenario object")
    else:
        resolved = scenario
    plant_params = _stored_params(document) if params is None else load_params(params)
    result = run_verify(document, plant_params, resolved, noise=noise, seed=seed, settle_s=settle_s,
                        options=options)
    if out is not None:
        write_verification(out, result)
    return result


def report(gain_file: PathLike | Design | GainDocument | Mapping[str, Any], out: PathLike | None = None,
           verifications: Sequence[VerificationResult | PathLike] = (), *, monte_carlo: PathLike | None = None,
           comparisons: Sequence[PathLike] = ()) -> Report:
    """Render the report of a gain file (self-contained HTML and a Markdown summary): ``hybridcert report``.

    Parameters
    ----------
    gain_file : str, os.PathLike, Design, GainDocument or Mapping
        The gains to report on (re-checked here, as by :func:`check`).
    out : str or os.PathLike, optional
        The HTML file to write; the Markdown summary goes beside it (``report.html`` -> ``report.md``). None:
        render only.
    verifications : sequence of VerificationResult or folder, default ()
        Verifications to show, in order: results of :func:`verify`, or folders it (``out=``) or
        ``hybridcert verify`` wrote. None given: the report has no scenario section.
    monte_carlo : str or os.PathLike, optional
        A folder written by ``hybridcert verify --monte-carlo N``.
    comparisons : sequence of folder, default ()
        Folders written by ``hybridcert compare``.

    Returns
    -------
    Report
        ``.html`` and ``.markdown`` texts, the per-scenario ``.headlines`` and the re-check counts.

    Raises
    ------
    GainFileError
        The gain file is missing or malformed.
    ReportInputError
        A verification, Monte Carlo or compare folder is missing or malformed, or ``out`` cannot be written.
    """
    from hybridcert.certificates.check import check_gain_file
    from hybridcert.certificates.report import (
        build_report,
        load_compare_dir,
        load_monte_carlo_dir,
        load_verification_dir,
        scenario_from_result,
        write_report,
    )

    document = _gain_document(gain_file)
    scenarios = [load_verification_dir(v) if _is_path(v) else scenario_from_result(v) for v in verifications]
    mc = load_monte_carlo_dir(monte_carlo) if monte_carlo is not None else None
    compared = [load_compare_dir(folder) for folder in comparisons]
    rendered = build_report(document, _gain_name(gain_file, document), scenarios, check_gain_file(document), mc,
                            comparisons=compared)
    if out is not None:
        write_report(out, rendered)
    return rendered
