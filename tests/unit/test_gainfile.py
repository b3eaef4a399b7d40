"""The gain file as one typed schema (observer/gainfile.py, docs/design.md §6) and the packed observer that the
numpy runtime and the C generator both consume (observer/packed.py)."""

from __future__ import annotations

import ast
import copy
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.base import HybridcertInputError
from hybridcert.models.automaton import Mode
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import measure
from hybridcert.observer import codegen
from hybridcert.observer.gainfile import (
    MODE_LABELS,
    SCHEMA_VERSION,
    GainDocument,
    GainFileError,
    read_gain_document,
    write_gain_document,
)
from hybridcert.observer.packed import pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from tests.support import cached_simulation, default_gain_document, default_synthesis

runner = CliRunner()
STEP_COLUMNS = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")


@pytest.fixture(scope="module")
def document() -> GainDocument:
    """The default synthesized gain document (the session's one synthesis)."""
    assert default_synthesis().failures == ()
    return default_gain_document()


@pytest.fixture(scope="module")
def gain_file(document, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("gainfile") / "gains.yaml"
    write_gain_document(path, document)
    return path


@pytest.fixture(scope="module")
def columns() -> dict[str, np.ndarray]:
    """The noisy default tip-out's measurements (5 s at 1 kHz)."""
    return measure(cached_simulation("default", "tip-out"), load_params().sensors, seed=3).columns


def _error_line(data: dict, source: str = "gains.yaml") -> str:
    with pytest.raises(GainFileError) as err:
        GainDocument.from_dict(data, source)
    message = str(err.value)
    assert "\n" not in message and isinstance(err.value, HybridcertInputError)
    return message


# ---------------------------------------------------------------------------------------------------------------
# the schema


def test_mode_labels_are_the_automatons_modes():
    assert tuple(m.label for m in Mode) == MODE_LABELS
    assert [m.value for m in Mode] == [1, 2, 3]  # q1, q2, q3 in the labels' order


def test_round_trip_of_the_synthesized_document(document, gain_file):
    d = document.to_dict()
    assert d["schema_version"] == SCHEMA_VERSION == 4
    again = GainDocument.from_dict(d)
    assert again.to_dict() == d
    assert again == document
    back = read_gain_document(gain_file)
    assert back.to_dict() == d and back.source == str(gain_file)
    assert yaml.safe_load(gain_file.read_text()) == d  # the file holds exactly the plain mapping
    # a mapping's key order carries no meaning: a file dumped with sorted keys reads the same
    assert GainDocument.from_dict(yaml.safe_load(yaml.safe_dump(d))).to_dict() == d
    # arrays are numpy (read-only) in the dataclasses, lists in the mapping
    L = back.modes["traverse"].detection_discrete.L
    assert isinstance(L, np.ndarray) and L.shape == (4, 3) and not L.flags.writeable
    assert isinstance(d["modes"]["traverse"]["detection_discrete"]["L"], list)
    assert tuple(back.modes) == MODE_LABELS


def test_every_record_shares_the_typed_fields(document):
    for r in document.certificates:
        assert isinstance(r.id, str) and r.kind and r.time in ("continuous", "discrete")
        assert isinstance(r.holds, bool) and isinstance(r.lhs, float) and isinstance(r.data, dict)


def test_a_missing_field_is_one_line_naming_its_path(document):
    d = document.to_dict()
    del d["runtime"]["gear_ratio"]
    assert _error_line(d) == "gains.yaml: runtime.gear_ratio: missing"
    d = document.to_dict()
    del d["modes"]["positive_contact"]["detection_discrete"]["F"]  # no silent default for older files' fields
    assert _error_line(d) == "gains.yaml: modes.positive_contact.detection_discrete.F: missing"
    d = document.to_dict()
    del d["certificates"][3]["kind"]
    assert _error_line(d) == "gains.yaml: certificates[3].kind: missing"


def test_a_malformed_matrix_is_one_line_naming_its_path(document):
    d = document.to_dict()
    L = d["modes"]["traverse"]["detection_discrete"]["L"]
    d["modes"]["traverse"]["detection_discrete"]["L"] = [row[:2] for row in L]
    assert _error_line(d) == "gains.yaml: modes.traverse.detection_discrete.L: expected a 4x3 matrix, got 4x2"
    d = document.to_dict()
    d["modes"]["negative_contact"]["estimation_discrete"]["G_entry"][2][0][1] = "x"
    message = _error_line(d)
    assert message.startswith("gains.yaml: modes.negative_contact.estimation_discrete.G_entry[2]: ")
    d = document.to_dict()
    d["certificates"][0]["lhs"] = "large"
    assert _error_line(d) == "gains.yaml: certificates[0].lhs: expected a number, got text"


def test_schema_1_is_refused_in_one_line(document):
    d = copy.deepcopy(document.to_dict())
    d["schema_version"] = 1
    assert _error_line(d) == "gains.yaml: schema 1: re-run synthesize"
    assert _error_line({"schema_version": 1}) == "gains.yaml: schema 1: re-run synthesize"


def test_schema_2_records_without_runtime_arrays_are_refused(document):
    """Schema 2's records did not name the runtime arrays they are about: such a file is refused in one line."""
    d = copy.deepcopy(document.to_dict())
    d["schema_version"] = 2
    for record in d["certificates"]:
        del record["runtime_arrays"]
    assert _error_line(d) == "gains.yaml: schema 2: re-run synthesize"
    d["schema_version"] = 4
    assert _error_line(d) == "gains.yaml: certificates[0].runtime_arrays: missing"


def test_schema_3_without_the_error_band_is_refused(document):
    """Schema 3 files have no T_hs error band (the runtime's band and std): refused in one line."""
    d = copy.deepcopy(document.to_dict())
    d["schema_version"] = 3
    del d["error_band"]
    assert _error_line(d) == "gains.yaml: schema 3: re-run synthesize"


def test_records_name_the_runtime_arrays_they_are_about(document):
    record = document.record("decay/detection/discrete/traverse")
    assert record.runtime_arrays == (
        "modes.traverse.detection_discrete.A", "modes.traverse.detection_discrete.C",
        "modes.traverse.detection_discrete.L", "modes.traverse.detection_discrete.P",
        "modes.traverse.detection_discrete.contraction", "modes.traverse.observable_basis")
    dwell = document.record("dwell_time/discrete")
    assert "modes.traverse.estimation_discrete.G_entry" in dwell.runtime_arrays
    assert "estimation.discrete.P" in dwell.runtime_arrays


@pytest.mark.parametrize("command", ["check", "verify", "replay"])
def test_schema_1_file_is_exit_2_at_the_cli(document, tmp_path, command):
    old = tmp_path / "old.yaml"
    d = document.to_dict()
    d["schema_version"] = 1
    old.write_text(yaml.safe_dump(d, sort_keys=False))
    log = tmp_path / "log.csv"
    log.write_text("t_s,T_m_ref_N_m,T_m_N_m,omega_m_rad_s,omega_w_rad_s,p_FW_Pa\n0,0,0,0,0,0\n0.001,0,0,0,0,0\n")
    args = {"check": ["check", str(old)],
            "verify": ["verify", str(old), "--scenario", "tip-out", "--out", str(tmp_path / "v")],
            "replay": ["replay", str(old), "--log", str(log), "--out", str(tmp_path / "r")]}[command]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 2, result.output
    assert result.stderr == f"error: {old}: schema 1: re-run synthesize\n"


# ---------------------------------------------------------------------------------------------------------------
# the packed observer


def _permuted(document: GainDocument, perm: list[int]) -> GainDocument:
    """The same observer in another state order: every state-indexed row and column permuted by ``perm``."""
    d = document.to_dict()
    states = d["coordinates"]["states"]
    d["coordinates"]["states"] = [states[i] for i in perm]
    d["scaling"]["states"] = {states[i]: d["scaling"]["states"][states[i]] for i in perm}

    def rows(M):
        return np.asarray(M)[perm].tolist()

    def both(M):
        return np.asarray(M)[np.ix_(perm, perm)].tolist()

    def cols(M):
        return np.asarray(M)[:, perm].tolist()

    for mode in d["modes"].values():
        for key in ("continuous", "sampled"):
            m = mode[key]
            m.update(A=both(m["A"]), B=rows(m["B"]), C=cols(m["C"]), F=rows(m["F"]))
        mode["observable_basis"] = rows(mode["observable_basis"])
        for time in ("continuous", "discrete"):
            e = mode[f"estimation_{time}"]
            e.update(G=rows(e["G"]), A=both(e["A"]), B=rows(e["B"]), C=cols(e["C"]))
            if "G_entry" in e:
                e["G_entry"] = [rows(G) for G in e["G_entry"]]
            if "G_loaded" in e:
                e["G_loaded"] = rows(e["G_loaded"])
    for est in d["estimation"].values():
        est["P"] = both(est["P"])
    mi = d.get("motor_inertia")
    if mi is not None:
        for key, how in (("A_low", both), ("A_high", both), ("B_low", rows), ("B_high", rows), ("P", both)):
            if mi.get(key) is not None:
                mi[key] = {label: how(M) for label, M in mi[key].items()}
    return GainDocument.from_dict(d, "permuted.yaml")


def test_state_indices_come_from_the_state_names(document, columns):
    identity = pack(_permuted(document, list(range(5))), ObserverOptions())
    packed = pack(document, ObserverOptions())
    assert_array_equal(identity.Mg, packed.Mg) and identity.i_T_hs == packed.i_T_hs == 3
    perm = [3, 1, 4, 0, 2]  # T_hs, omega_m, T_load, T_m, omega_w
    other = pack(_permuted(document, perm), ObserverOptions())
    assert (other.i_T_hs, other.i_T_load, other.output_states) == (0, 2, (3, 1, 4))
    ref = HybridStateObserver(packed).run(columns)
    got = HybridStateObserver(other).run(columns)
    assert_array_equal(got["mode_hat"], ref["mode_hat"])
    for name in ("T_hs_hat_N_m", "theta_b_hat_rad", "residual_contact", "residual_traverse"):
        assert_allclose(got[name], ref[name], rtol=1e-9, atol=1e-9, err_msg=name)
    assert_allclose(got["x_hat"], ref["x_hat"][:, perm], rtol=1e-9, atol=1e-9)


def test_a_document_without_T_hs_is_an_error_naming_it(document):
    d = document.to_dict()
    d["coordinates"]["states"][3] = "T_shaft_N_m"
    d["scaling"]["states"] = {("T_shaft_N_m" if k == "T_hs_N_m" else k): v for k, v in d["scaling"]["states"].items()}
    renamed = GainDocument.from_dict(d, "renamed.yaml")  # a valid document, but not one the observer can run
    with pytest.raises(GainFileError, match=r"^renamed.yaml: coordinates.states: no state 'T_hs_N_m'"):
        pack(renamed, ObserverOptions())
    with pytest.raises(GainFileError, match="T_hs_N_m"):
        HybridStateObserver(renamed)


def test_numpy_and_c_consume_the_same_packed_value(document, gain_file):
    options = ObserverOptions(guard_filter_samples=7, impact_shaft_torque=False)
    packed = pack(read_gain_document(gain_file), options)
    observer = HybridStateObserver(packed)
    assert observer.packed is packed and observer.options is options
    files = codegen.generate(packed)
    assert codegen.generate(observer.packed) == files
    direct = codegen.generate(pack(document, options))  # the same document, not read from the file
    assert {k: v.replace("synthesized gain file", "gains.yaml") for k, v in direct.items()} == files
    from_file = HybridStateObserver.from_gain_file(gain_file, options)
    assert codegen.generate(from_file.packed) == files
    with pytest.raises(ValueError, match="carries its options"):
        HybridStateObserver(packed, ObserverOptions())


def test_codegen_reads_no_private_attribute():
    tree = ast.parse(Path(codegen.__file__).read_text(encoding="utf-8"))
    private = sorted({node.attr for node in ast.walk(tree) if isinstance(node, ast.Attribute)
                      and node.attr.startswith("_") and not node.attr.startswith("__")})
    assert private == []
    assert "runtime" not in {alias.name.rsplit(".", 1)[-1] for node in ast.walk(tree)
                             if isinstance(node, ast.ImportFrom) for alias in node.names} | {
        node.module.rsplit(".", 1)[-1] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}


def test_run_returns_the_full_state_estimate_of_step(document, columns):
    ref = HybridStateObserver(document)
    n = 3500  # the start, the tip-out's traverse and the entry into negative contact
    head = {name: np.asarray(values)[:n] for name, values in columns.items()}
    estimates = [ref.step(*row) for row in np.column_stack([head[c] for c in STEP_COLUMNS]).tolist()]
    out = HybridStateObserver(document).run(head)
    assert out["x_hat"].shape == (n, len(document.state_names))
    assert_allclose(out["x_hat"], np.array([e.x_hat for e in estimates]), rtol=1e-12, atol=1e-9)
    assert [e.mode for e in estimates] == list(out["mode_hat"])
    assert {"positive_contact", "traverse", "negative_contact"} <= set(out["mode_hat"])
    assert_allclose(out["T_hs_hat_N_m"], [e.T_hs_N_m for e in estimates], rtol=1e-12, atol=1e-9)
