"""The rule of the gain file: any edit of a value that changes what the runtime outputs turns ``check`` red (exit 1);
a re-serialisation that changes nothing (key order, float formatting) keeps it green (exit 0).

The leaves are the numeric values the runtime reads, found by tracing :func:`hybridcert.observer.packed.pack` on the
default gain document (every attribute and key it reads, with the schema's aliases resolved). Each is edited one at
a time (scaled by 1.5; a zero gets ``1e-3`` times the largest entry of its array; a switch such as
``runtime.impact_shaft_torque`` is negated, a count such as ``runtime.impact_backdate_samples`` gets one more); the
edit must change a replay of
0.5 s of a noisy tip-out around its traverse, and ``check`` must fail. ``make test`` runs the first, middle and last
entry of every array and every scalar; the full enumeration is marked ``slow``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from typing import Any

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.certificates.check import check_gain_file
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import measure
from hybridcert.observer.gainfile import GainDocument, GainFileError
from hybridcert.observer.packed import pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from tests.support import cached_simulation, default_gain_dict, default_gain_document

runner = CliRunner()

WINDOW_S = (3.0, 3.5)
"""The replayed part of the tip-out: the traverse and both contacts around it."""

ZERO_EDIT = 1e-3
"""A zero entry is edited to this times the largest entry of its array (1e-3 for an all-zero array)."""

SCALE_EDIT = 1.5
"""A nonzero entry is multiplied by this."""

ALIASES = {"W": ("observable_basis",), "entry_gains": ("G_entry",),
           "shaft_relaxation_s": ("half_shaft_stiffness_N_m_per_rad", "half_shaft_damping_N_m_s_per_rad")}
"""The schema's properties that ``pack`` reads, and the stored fields behind them."""


# ------------------------------------------------------------------------------------- what the runtime reads


class _Tracer:
    """Wraps a part of the gain document and records the dotted path of every value read through it."""

    def __init__(self, obj: Any, path: str, seen: set[str]):
        self._obj, self._path, self._seen = obj, path, seen

    def _wrap(self, value: Any, path: str) -> Any:
        if dataclasses.is_dataclass(value) or isinstance(value, dict):
            return _Tracer(value, path, self._seen)
        self._seen.add(path)
        return value

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._obj, name)
        if callable(value) and not dataclasses.is_dataclass(value):
            return value
        stored = ALIASES.get(name, (name,))
        if name in ALIASES:
            for field in stored:
                self._seen.add(f"{self._path}.{field}")
            return value
        return self._wrap(value, f"{self._path}.{name}" if self._path else name)

    def __getitem__(self, key: str) -> Any:
        return self._wrap(self._obj[key], f"{self._path}.{key}")

    def __len__(self) -> int:
        return len(self._obj)


@functools.cache
def runtime_paths() -> tuple[str, ...]:
    """The dotted paths of every numeric value ``pack`` reads from the default document."""
    seen: set[str] = set()
    pack(_Tracer(default_gain_document(), "", seen), ObserverOptions())  # type: ignore[arg-type]
    doc = default_gain_dict()
    out = []
    for path in sorted(seen):
        value = _get(doc, path)
        if _is_numeric(value):
            out.append(path)
    return tuple(out)


def _get(doc: dict, path: str) -> Any:
    node: Any = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _is_numeric(value: Any) -> bool:
    if value is None:
        return False
    if isinstance(value, bool):
        return True  # a runtime switch (runtime.impact_shaft_torque): edited by negation
    if isinstance(value, int | float):
        return True
    if isinstance(value, list):
        return len(value) > 0 and all(_is_numeric(v) for v in value)
    return False


def leaves() -> list[tuple[str, tuple[int, ...]]]:
    """(path, index) of every numeric entry the runtime reads (index () for a scalar)."""
    doc = default_gain_dict()
    out = []
    for path in runtime_paths():
        arr = np.asarray(_get(doc, path), dtype=float)
        out += [(path, idx) for idx in np.ndindex(arr.shape)] if arr.ndim else [(path, ())]
    return out


def subset() -> list[tuple[str, tuple[int, ...]]]:
    """The first, middle and last entry of every array, and every scalar."""
    by_path: dict[str, list[tuple[int, ...]]] = {}
    for path, idx in leaves():
        by_path.setdefault(path, []).append(idx)
    out = []
    for path, idxs in by_path.items():
        picks = sorted({0, len(idxs) // 2, len(idxs) - 1})
        out += [(path, idxs[j]) for j in picks]
    return out


def edited(doc: dict, path: str, idx: tuple[int, ...]) -> dict:
    """A copy of ``doc`` with one entry edited (x 1.5, or a zero moved by 1e-3 of its array's largest entry)."""
    bad = copy.deepcopy(doc)
    parts = path.split(".")
    parent = _get(bad, ".".join(parts[:-1])) if len(parts) > 1 else bad
    if isinstance(parent[parts[-1]], bool):  # a switch: the other setting
        parent[parts[-1]] = not parent[parts[-1]]
        return bad
    if isinstance(parent[parts[-1]], int):  # a count (runtime.impact_backdate_samples): one more
        parent[parts[-1]] += 1
        return bad
    arr = np.asarray(parent[parts[-1]], dtype=float)
    value = arr[idx] if idx else float(arr)
    if value != 0.0:
        new = value * SCALE_EDIT
    else:
        biggest = float(np.max(np.abs(arr))) if arr.size else 0.0
        new = ZERO_EDIT * (biggest if biggest > 0 else 1.0)
    if idx:
        arr[idx] = new
        parent[parts[-1]] = arr.tolist()
    else:
        parent[parts[-1]] = new
    return bad


# ------------------------------------------------------------------------------------------------- replay


@functools.cache
def _columns() -> dict[str, np.ndarray]:
    m = measure(cached_simulation("default", "tip-out"), load_params().sensors, seed=3)
    t = np.asarray(m.columns["t_s"])
    sel = (t >= WINDOW_S[0]) & (t < WINDOW_S[1])
    return {k: np.asarray(v)[sel] for k, v in m.columns.items()}


def replay(doc: dict | GainDocument) -> dict[str, np.ndarray]:
    document = doc if isinstance(doc, GainDocument) else GainDocument.from_dict(doc, "tampered gain file")
    return HybridStateObserver(document).run(_columns())


@functools.cache
def _reference() -> dict[str, np.ndarray]:
    return replay(default_gain_document())


def replay_changes(doc: dict) -> bool:
    """Whether the replay of ``doc`` differs from the default's on any sample of any output."""
    out, ref = replay(doc), _reference()
    for key, value in ref.items():
        a, b = np.asarray(out[key]), np.asarray(value)
        if a.shape != b.shape or not np.array_equal(a, b):
            return True
    return False


def failures(doc: dict) -> list[str]:
    return [f"{r.id}: {r.note}" for r in check_gain_file(doc) if not r.holds]


def _run_leaves(cases: tuple[tuple[str, tuple[int, ...]], ...]) -> dict[str, Any]:
    """Each edit: whether it changes the replay, and whether check then fails."""
    doc = default_gain_dict()
    changed, no_effect, green, red_anyway, refused = [], [], [], [], []
    for path, idx in cases:
        name = f"{path}{list(idx) if idx else ''}"
        bad = edited(doc, path, idx)
        try:
            GainDocument.from_dict(bad, "tampered gain file")
        except GainFileError:  # the schema refuses it: every reader (check: exit 2) and the runtime reject the file
            refused.append(name)
            continue
        red = bool(failures(bad))
        if not replay_changes(bad):
            no_effect.append(name)
            if red:
                red_anyway.append(name)
            continue
        changed.append(name)
        if not red:
            green.append(name)
    return {"n": len(cases), "changed": changed, "no_effect": no_effect, "green": green, "red_anyway": red_anyway,
            "refused": refused}


@functools.cache
def _summary(which: str) -> dict[str, Any]:
    return _run_leaves(tuple(subset() if which == "subset" else leaves()))


def _assert_rule(summary: dict[str, Any]) -> None:
    assert summary["changed"], "no edit changed the replay: the log does not exercise the runtime"
    assert summary["green"] == [], f"edits that change the replay but leave check green: {summary['green']}"


def _skip_no_effect(summary: dict[str, Any]) -> None:
    if summary["no_effect"]:
        pytest.skip(f"{len(summary['no_effect'])} of {summary['n']} edits change no replay output of this log "
                    f"(values the runtime reads that have no effect here; check is not asserted on them, "
                    f"{len(summary['red_anyway'])} of them turn it red anyway): {', '.join(summary['no_effect'])}")


# --------------------------------------------------------------------------------------------------- tests


def test_the_traced_leaves_are_what_the_runtime_reads():
    paths = set(runtime_paths())
    for mode in ("negative_contact", "traverse", "positive_contact"):
        for key in ("A", "B", "C", "G", "G_entry", "G_loaded"):
            assert f"modes.{mode}.estimation_discrete.{key}" in paths
        assert f"modes.{mode}.observable_basis" in paths
    for mode in ("traverse", "positive_contact"):
        for key in ("A", "B", "C", "L", "F", "sigma"):
            assert f"modes.{mode}.detection_discrete.{key}" in paths
    for key in ("T_hb_N_m_per_Pa", "gear_ratio", "backlash_half_gap_rad", "half_shaft_stiffness_N_m_per_rad",
                "half_shaft_damping_N_m_s_per_rad", "load_rate_offset_N_m_per_s", "load_schedule_N_m",
                "impact_shaft_torque", "impact_backdate_samples"):
        assert f"runtime.{key}" in paths
    assert "sample_time_s" in paths and "scaling.states.T_hs_N_m" in paths and "scaling.outputs.T_m_N_m" in paths
    # the negative-contact generator is not run (the contact generator is the positive flank's); its F is (drift)
    assert "modes.negative_contact.detection_discrete.L" not in paths
    assert not any(p.startswith("certificates") or ".P" in p for p in paths)


def test_default_file_is_green():
    assert failures(default_gain_dict()) == []


def test_every_edit_that_changes_a_replay_turns_check_red_subset():
    _assert_rule(_summary("subset"))


def test_edits_without_effect_on_the_replay_subset():
    _skip_no_effect(_summary("subset"))


@pytest.mark.slow
def test_every_edit_that_changes_a_replay_turns_check_red_full():
    _assert_rule(_summary("full"))


@pytest.mark.slow
def test_edits_without_effect_on_the_replay_full():
    _skip_no_effect(_summary("full"))


def _dwell(doc: dict, time: str = "discrete") -> dict:
    return next(r for r in doc["certificates"] if r["id"] == f"dwell_time/{time}")


def _scale(doc: dict, path: str, factor: float) -> None:
    parts = path.split(".")
    parent = _get(doc, ".".join(parts[:-1]))
    parent[parts[-1]] = (np.asarray(parent[parts[-1]], dtype=float) * factor).tolist()


def _named_observers() -> dict[str, tuple[Any, str]]:
    """name: (the edit of a gain file's mapping, a fragment the failing check's output must contain)."""
    def g_x20(d):
        _scale(d, "modes.positive_contact.estimation_discrete.G", 20.0)

    def no_entry(d):
        for mode in d["modes"].values():
            mode["estimation_discrete"].pop("G_entry")

    def loaded_x3(d):
        _scale(d, "modes.traverse.estimation_discrete.G_loaded", 3.0)

    def traverse_a(d):
        d["modes"]["traverse"]["estimation_discrete"]["A"] = copy.deepcopy(
            d["modes"]["positive_contact"]["estimation_discrete"]["A"])

    def one_l(d):
        L = d["modes"]["positive_contact"]["detection_discrete"]["L"]
        L[0][0] *= 10.0

    def sigma(d):
        for mode in d["modes"].values():
            mode["detection_discrete"]["sigma"] *= 0.1

    def damping(d):
        d["runtime"]["half_shaft_damping_N_m_s_per_rad"] *= 10.0

    def gear(d):
        d["runtime"]["gear_ratio"] = 8.5

    def alpha(d):
        d["runtime"]["backlash_half_gap_rad"] *= 1.5

    def brake(d):
        d["runtime"]["T_hb_N_m_per_Pa"] *= 2.0

    def basis(d):
        W = np.asarray(d["modes"]["traverse"]["observable_basis"], dtype=float)
        c, s = math.cos(0.1), math.sin(0.1)
        W[:, [0, 1]] = W[:, [0, 1]] @ np.array([[c, -s], [s, c]])  # still orthonormal, another basis
        d["modes"]["traverse"]["observable_basis"] = W.tolist()

    def no_records(d):
        d["certificates"] = []

    def no_dwell(d):
        d["certificates"] = [r for r in d["certificates"] if r["id"] != "dwell_time/discrete"]

    def twice(d):
        d["certificates"].append(copy.deepcopy(d["certificates"][0]))

    def jump_zero(d):
        rec = _dwell(d)
        rec["data"]["jump_magnitude"] = 0.0
        rec["data"]["ultimate_bound"] *= 0.5
        rec["assumptions"]["envelope"]["T_hs_jump_N_m"] = 0.0

    def rho_required(d):
        rec = _dwell(d)
        rec["data"]["rho_required"] = 0.99
        rec["rhs"] = 0.99

    def backdate(d):
        d["runtime"]["impact_backdate_samples"] = 0

    def shaft_torque_off(d):
        d["runtime"]["impact_shaft_torque"] = False

    def input_mismatch(d):
        items = _dwell(d)["data"]["mismatches"][1]
        items[0]["N"] = (2.0 * np.asarray(items[0]["N"], dtype=float)).tolist()

    return {
        "G x20": (g_x20, "modes.positive_contact.estimation_discrete.G"),
        "G_entry removed": (no_entry, "modes.negative_contact.estimation_discrete.G_entry"),
        "G_loaded x3": (loaded_x3, "decay/estimation_loaded/discrete/traverse"),
        "traverse estimator A = contact A": (traverse_a, "modes.traverse.estimation_discrete.A"),
        "one L entry x10": (one_l, "modes.positive_contact.detection_discrete.L"),
        "sigma x0.1": (sigma, "threshold/discrete/traverse"),
        "shaft damping x10": (damping, "runtime.half_shaft_damping_N_m_s_per_rad"),
        "gear ratio 8.5": (gear, "runtime.gear_ratio (8.5, expected 7.881)"),
        "lash alpha x1.5": (alpha, "runtime.backlash_half_gap_rad"),
        "brake gain x2": (brake, "runtime.T_hb_N_m_per_Pa"),
        "observable basis rotated": (basis, "modes.traverse.detection_discrete.A"),
        "certificates: []": (no_records, "dwell_time/discrete (missing)"),
        "dwell record deleted": (no_dwell, "dwell_time/discrete (missing)"),
        "record id twice": (twice, "(more than once)"),
        "jump box 0, smaller Z": (jump_zero, "data.jump_magnitude"),
        "rho_required 0.99": (rho_required, "data.rho_required"),
        "impact back-dating 0": (backdate, "data.impact_backdate_samples"),
        "impact shaft torque off": (shaft_torque_off, "data.impact_shaft_torque"),
        "dwell input mismatch N": (input_mismatch, "data.mismatches[traverse][plant_mode=negative_contact].N"),
    }


@pytest.mark.parametrize("name", list(_named_observers()))
def test_named_broken_observers_are_red(name, tmp_path):
    edit, fragment = _named_observers()[name]
    doc = default_gain_dict()
    edit(doc)
    path = tmp_path / "gains.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    result = runner.invoke(cli.app, ["check", str(path)])
    assert result.exit_code == 1, result.output
    failed = [line for line in result.output.splitlines() if line.startswith("FAILED")]
    assert failed and any(fragment in line for line in failed), "\n".join(failed)


class _ReprDumper(yaml.SafeDumper):
    """Floats as '%.17g' (not PyYAML's repr): another spelling of the same doubles."""


def _g17(dumper: yaml.SafeDumper, value: float) -> yaml.Node:
    if not math.isfinite(value):
        return yaml.SafeDumper.represent_float(dumper, value)
    text = f"{value:.17g}"
    if "e" not in text and "." not in text:
        text += ".0"
    return dumper.represent_scalar("tag:yaml.org,2002:float", text)


_ReprDumper.add_representer(float, _g17)


@pytest.mark.parametrize("style", ["sorted keys", "%.17g floats", "flow style"])
def test_reserialised_files_stay_green(style, tmp_path):
    doc = default_gain_dict()
    if style == "sorted keys":
        text = yaml.safe_dump(doc, sort_keys=True)
    elif style == "%.17g floats":
        text = yaml.dump(doc, Dumper=_ReprDumper, sort_keys=False)
    else:
        text = yaml.safe_dump(doc, default_flow_style=True, width=80)
    path = tmp_path / "gains.yaml"
    path.write_text(text)
    again = yaml.safe_load(text)
    assert not replay_changes(again)
    result = runner.invoke(cli.app, ["check", str(path)])
    assert result.exit_code == 0, result.output
