"""What the saved folders do not hold, simulated again: a run's measured inputs and a comparison's per-sample errors.

A verification folder holds the truth and the estimates at each sample (``estimates.csv``), not the inputs the
observer saw (torque command, motor torque, brake pressure); a compare folder holds each estimator's metrics
(``compare.json``), not its estimates. Both runs are deterministic: the scenario's settings, the plant's parameters
and the noise seed the folder names give the same samples again. So the report simulates them once more and keeps
the result only when it agrees with what the folder holds:

- the inputs (:func:`measured_inputs`) when the re-simulated ``T_hs`` truth equals the ``T_hs_N_m`` column of
  ``estimates.csv`` at every sample (within :data:`TRUTH_RTOL` of the peak: the file keeps 10 significant digits),
  on the plant whose parameters hash to the run's ``plant_parameters_sha256`` (the gain file's car, or the folder's
  ``parameters.yaml``, as a Monte Carlo worst run has);
- the traces (:func:`comparison_traces`) when every re-run estimator's ``T_hs`` rms and maximum error equal those of
  ``compare.json`` within :data:`METRIC_RTOL` (``compare`` runs on the gain file's car unless ``--params`` changed
  it, which ``compare.json`` does not record: such a folder's traces are then not drawn).

Otherwise the data carries a note saying why the panel is missing; a re-run never fails the report. Nothing here
changes what a verification judged: the verdicts, metrics and estimates shown are those of the folders.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hybridcert.base import HybridcertInputError
from hybridcert.certificates.report.inputs import INPUT_COLUMNS, ScenarioData

if TYPE_CHECKING:
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.models.plant import Plant
    from hybridcert.observer.gainfile import GainDocument

TRUTH_RTOL = 1e-7
"""Largest difference of the re-simulated ``T_hs`` truth from ``estimates.csv``, relative to its peak (at least
1 N m), for the inputs to be taken as the run's (the file rounds to 10 significant digits)."""
METRIC_RTOL = 1e-6
"""Largest relative difference of a re-run estimator's ``T_hs`` rms and maximum error from ``compare.json``."""


class Plants:
    """The plants built for one report, one per parameter set (a plant compiles its model once)."""

    def __init__(self) -> None:
        self._plants: dict[str, Plant] = {}

    def get(self, params: PowertrainParams) -> Plant:
        from hybridcert.models.plant import build_plant

        key = params.content_hash()
        if key not in self._plants:
            self._plants[key] = build_plant(params)
        return self._plants[key]


def gain_file_parameters(doc: GainDocument) -> PowertrainParams:
    """The car the gain file was designed for (its ``parameters`` over the bundled defaults)."""
    from hybridcert.models.parameters import load_params

    return load_params().with_overrides(doc.parameters.to_dict(), source=f"{doc.source}: parameters")


def _run_parameters(data: ScenarioData, doc: GainDocument, known: Sequence[tuple[str, PowertrainParams]] = ()
                    ) -> tuple[PowertrainParams | None, str]:
    """The parameters of the plant a verification ran on, and where they come from (None: not known, and why)."""
    from hybridcert.models.parameters import load_params

    gain_file = data.summary.get("gain_file") or {}
    wanted = gain_file.get("plant_parameters_sha256")
    candidates: list[tuple[str, PowertrainParams]] = [("the gain file's car", gain_file_parameters(doc)), *known]
    if data.parameters_file is not None:
        try:
            candidates.append((Path(data.parameters_file).name, load_params(data.parameters_file)))
        except HybridcertInputError as err:
            return None, f"its parameters.yaml cannot be read ({err})"
    for where, params in candidates:
        if wanted is None and gain_file.get("plant_parameters_equal_gain_file") and where == candidates[0][0]:
            return params, where
        if wanted is not None and params.content_hash() == wanted:
            return params, where
    return None, ("the run's plant is not the gain file's car and its folder holds no parameters.yaml "
                  "(verify --params or --set)")


def measured_inputs(data: ScenarioData, doc: GainDocument, plants: Plants | None = None,
                    known: Sequence[tuple[str, PowertrainParams]] = ()) -> ScenarioData:
    """``data`` with its measured inputs (:data:`~.inputs.INPUT_COLUMNS`) simulated again, or a note why not.

    Parameters
    ----------
    data
        One verification (its scenario, settings, noise seed and plant parameters' hash).
    doc
        The gain file the report is about.
    plants
        Plants already built for this report.
    known
        Further cars the run may have been simulated on, as ``(where, parameters)`` (the report's own runs: the
        car of ``--params``/``--set``); the one whose hash is the run's ``plant_parameters_sha256`` is taken.

    Returns
    -------
    ScenarioData
        A copy with ``inputs`` (None when the run cannot be reproduced) and ``inputs_note``.
    """
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.models.sensors import measure, sample_indices
    from hybridcert.models.simulate import simulate

    params, where = _run_parameters(data, doc, known)
    if params is None:
        return dataclasses.replace(data, inputs=None, inputs_note=f"inputs not shown: {where}")
    settings = (data.summary.get("scenario") or {}).get("settings") or {}
    try:
        scenario = get_scenario(data.name, **settings)
        result = simulate((plants or Plants()).get(params), scenario)
        columns = measure(result, params.sensors, seed=data.seed if data.seed is not None else 0,
                          noise=data.noise).columns
        rows = sample_indices(result, params.sensors.sample_time_s)
    except (HybridcertInputError, ValueError) as err:
        return dataclasses.replace(data, inputs=None, inputs_note=f"inputs not shown: the run cannot be simulated "
                                                                  f"again ({err})")
    truth = np.asarray(data.series["T_hs_N_m"], dtype=float)
    again = result.signal("T_hs")[rows]
    t_again = np.asarray(columns["t_s"], dtype=float)
    t_file = np.asarray(data.series["t_s"], dtype=float)
    if again.size != truth.size or not np.allclose(t_again, t_file, rtol=0, atol=1e-9):
        return dataclasses.replace(data, inputs=None, inputs_note=(
            f"inputs not shown: simulated again, the run has {again.size} samples, estimates.csv {truth.size}"))
    peak = max(1.0, float(np.max(np.abs(truth)))) if truth.size else 1.0
    worst = float(np.max(np.abs(again - truth))) if truth.size else 0.0
    if worst > TRUTH_RTOL * peak:
        return dataclasses.replace(data, inputs=None, inputs_note=(
            f"inputs not shown: simulated again, T_hs differs from estimates.csv by up to {worst:.3g} N m "
            "(another version of the plant model?)"))
    inputs = {name: np.asarray(columns[name], dtype=float) for name in INPUT_COLUMNS}
    seed = f"noise seed {data.seed}" if data.noise else "no noise"
    note = (f"inputs as measured, simulated again from the scenario's settings on {where} ({seed}); the "
            f"re-simulated T_hs equals estimates.csv to {worst:.2g} N m")
    return dataclasses.replace(data, inputs=inputs, inputs_note=note)


def comparison_traces(table: Mapping[str, Any], doc: GainDocument, plants: Plants | None = None
                      ) -> tuple[dict[str, Any] | None, str]:
    """The per-sample ``T_hs`` errors of every estimator of one compare folder, run again, or a note why not.

    Parameters
    ----------
    table
        A compare folder (:func:`~.inputs.load_compare_dir`).
    doc
        The gain file the report is about.
    plants
        Plants already built for this report.

    Returns
    -------
    (dict or None, str)
        ``{"t_s", "mode", "T_hs_N_m", "errors": {estimator: T_hs^ - T_hs}}`` and a note on how they were obtained;
        None with the reason when the re-run does not reproduce ``compare.json``.
    """
    from hybridcert.certificates.verification.baselines import compare
    from hybridcert.models.scenarios import get_scenario

    params = gain_file_parameters(doc)
    try:
        scenario = get_scenario(str(table["scenario"]), **dict(table.get("settings") or {}))
        seed = table.get("seed")
        comparison = compare(doc, params, scenario, noise=bool(table.get("noise")),
                             seed=int(seed) if isinstance(seed, int) else 0, plant=(plants or Plants()).get(params))
    except (HybridcertInputError, ValueError) as err:
        return None, f"Error traces not shown: the comparison cannot be run again ({err})."
    if comparison.truth is None:
        return None, "Error traces not shown: the comparison ran again without its truth."
    rows = {row["estimator"]: row for row in comparison.rows}
    for saved in table.get("estimators") or []:
        row = rows.get(saved["name"])
        if row is None or saved["name"] not in comparison.runs:
            return None, f"Error traces not shown: this version has no estimator '{saved['name']}'."
        for key in ("T_hs_rms_error_N_m", "T_hs_max_error_percent_of_peak"):
            a, b = saved.get(key), row.get(key)
            if a is None or b is None:
                continue
            if abs(float(b) - a) > METRIC_RTOL * max(abs(a), 1e-12):
                return None, (f"Error traces not shown: run again, {saved['name']} gives {key} {float(b):.6g} "
                              f"against {a:.6g} in compare.json (compare on another car, --params or --set?).")
    truth = comparison.truth
    errors = {name: np.asarray(comparison.runs[name].T_hs_hat, dtype=float) - np.asarray(truth.T_hs, dtype=float)
              for name in rows if name in comparison.runs}
    traces = {"t_s": np.asarray(truth.t_s, dtype=float), "mode": np.asarray(truth.mode).astype(str),
              "T_hs_N_m": np.asarray(truth.T_hs, dtype=float), "errors": errors}
    return traces, ("Each estimator was run again on the folder's scenario and noise seed, on the gain file's "
                    "car; its T_hs errors equal those of compare.json.")
