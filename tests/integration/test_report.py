"""``hybridcert report``: the HTML report and its Markdown summary for a synthesized gain file, from saved
verification, compare and Monte Carlo folders and from runs of its own; what an engineer mails (the first screen,
the band drawn, the size and height budget); the bad-input contract; the helpers."""

from __future__ import annotations

import base64
import dataclasses
import functools
import json
import re
from pathlib import Path

import markupsafe
import numpy as np
import pytest
from markupsafe import escape
from numpy.testing import assert_allclose
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.certificates import report as rp
from hybridcert.certificates.verification.montecarlo import summarise
from hybridcert.certificates.verification.verify import VerificationResult, verify, write_verification
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.observer.gainfile import SCHEMA_VERSION, GainDocument, GainFileError
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_plant, default_gain_dict

runner = CliRunner()
SCENARIO = "tip-in"
DURATION_S = 1.5
PNG_URI = "data:image/png;base64,"


def _doc() -> dict:
    return default_gain_dict()


@functools.cache
def _verified() -> VerificationResult:
    return verify(_doc(), load_params(), get_scenario(SCENARIO, duration_s=DURATION_S), noise=True, seed=0,
                  plant=cached_plant("default"))


def _monte_carlo_summary(result: VerificationResult) -> dict:
    """A monte_carlo.json as ``hybridcert verify --monte-carlo`` writes it, from runs shaped like ``run_one``'s."""
    m = result.metrics
    runs = []
    for k, scale in enumerate((1.0, 1.3, 0.8, 1.6)):
        runs.append({
            "index": k, "noise_seed": 100 + k, "overrides": {"vehicle": {"mass_kg": 1360.0 * scale}},
            "passed": result.passed, "verdicts": {c.id: c.verdict for c in result.certificates},
            "measured_verdicts": {c.id: c.details.get("measured_verdict", c.verdict) for c in result.certificates},
            "metrics": {key: None if m[key] is None else m[key] * scale
                        for key in ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m", "theta_b_max_error_rad",
                                    "convergence_time_s")},
            "detection_delays_s": m["detection_delays_s"], "mode_sequence_true": m["mode_sequence_true"],
            "mode_sequence_estimated": m["mode_sequence_estimated"],
            "mode_sequence_exact": m["mode_sequence_true"] == m["mode_sequence_estimated"], "wrong_side_samples": 0,
        })
    summary = summarise(runs, seed=7, fraction=0.1, scenario=SCENARIO).to_dict()
    summary["wall_time_s"], summary["executor"] = 1.0, "process pool (test)"
    return summary


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report_inputs")
    gains = root / "gains.yaml"
    write_gain_file(gains, _doc())
    write_verification(root / "verification", _verified())
    (root / "mc").mkdir()
    (root / "mc" / "monte_carlo.json").write_text(json.dumps(_monte_carlo_summary(_verified())))
    done = runner.invoke(cli.app, ["compare", str(gains), "--scenario", SCENARIO, "--duration-s", str(DURATION_S),
                                   "-o", str(root / "compare")])
    assert done.exit_code == 0, done.output
    return {"gains": gains, "verification": root / "verification", "mc": root / "mc", "compare": root / "compare",
            "root": root}


@pytest.fixture(scope="module")
def made(inputs, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("report_out") / "sub" / "report.html"
    result = runner.invoke(cli.app, ["report", str(inputs["gains"]), "--verification", str(inputs["verification"]),
                                     "--monte-carlo", str(inputs["mc"]), "--compare", str(inputs["compare"]),
                                     "--out", str(out)])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    return {"out": out, "html": out.read_text(encoding="utf-8"), "stdout": result.stdout}


def test_report_has_the_sections_and_numbers(made):
    html = made["html"]
    for heading in ("At a glance", "Plant and parameters", "Design spec", "Structural analysis",
                    "Certificates and independent re-check", "Scenarios: verification in simulation", "Monte Carlo",
                    "Indistinguishable modes and the tie-break", "Against the estimators"):
        assert heading in html, heading
    doc = _doc()
    for label in ("traverse", "positive_contact"):
        for time in ("discrete", "continuous"):
            sigma = doc["modes"][label][f"detection_{time}"]["sigma"]
            assert f"<strong>{rp.fmt_number(sigma)}</strong>" in html, (label, time, sigma)
    for record in doc["certificates"]:
        assert record["id"] in html
    assert str(escape(doc["certificates"][0]["statement"])) in html  # autoescaped: "<=" is "&lt;="
    # the parameters with units from the key names
    assert re.search(r">half_shaft_stiffness_N_m_per_rad</td><td class=\"num\">8000</td><td class=\"nw\">N m/rad<",
                     html)
    # the structural analysis: rank and the unobservable eigenvalue of the traverse in observer coordinates
    assert "4/5" in html and "T_hs_N_m 1" in html
    # the verdict of one certificate as the verifier gave it
    entry = _verified().verdict("detection_delay/discrete/traverse")
    pattern = (r"detection_delay/discrete/traverse</span></td>\s*<td class=\"verdict-"
               + re.escape(entry.verdict.replace(" ", "-")) + r"\">" + re.escape(entry.verdict) + "<")
    assert re.search(pattern, html), entry.verdict
    assert "tip-in (noise, seed 0)" in html
    # the Monte Carlo section: 4 runs, the verdict counts of a certificate
    assert "4 runs of <strong>tip-in</strong>" in html
    assert "Percentiles over the runs" in html and "Verdicts over the runs" in html


def test_report_is_self_contained(made):
    html = made["html"]
    images = re.findall(r'src="(data:image/png;base64,[^"]+)"', html)
    # overview + zoom of the tip-in's transitions + Monte Carlo histograms
    assert len(images) >= 3 and html.count(PNG_URI) == len(images)
    for uri in images:
        assert base64.b64decode(uri[len(PNG_URI):])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", html, re.IGNORECASE)
    assert not re.search(r"url\(\s*['\"]?\s*(https?:)?//", html, re.IGNORECASE)
    assert "<link" not in html and "<script" not in html
    assert "http://" not in html and "https://" not in html


def test_markdown_summary_and_terminal_table(made):
    md_path = made["out"].with_suffix(".md")
    assert md_path.exists()
    md = md_path.read_text(encoding="utf-8")
    head = rp.headline(rp.scenario_from_result(_verified()))
    n = len(_doc()["certificates"])
    assert f"{n} of {n} certificate records hold" in md
    assert "| tip-in (noise, seed 0) |" in md and rp.fmt_percent(head.T_hs_max_error_fraction_of_peak) in md
    assert "4 runs of tip-in" in md
    out = made["stdout"]
    assert "tip-in (noise, seed 0)" in out
    assert f"{head.counts['holds']}/{head.certified_total}" in out
    assert rp.fmt_percent(head.T_hs_max_error_fraction_of_peak) in out
    assert f"{n} of {n} hold in the gain file" in out
    assert str(made["out"]) in " ".join(out.split())


def test_saved_folder_and_memory_agree(inputs):
    loaded = rp.load_verification_dir(inputs["verification"])
    memory = rp.scenario_from_result(_verified())
    assert loaded.summary == memory.summary
    assert rp.headline(loaded) == rp.headline(memory)
    for name in ("t_s", "T_hs_N_m", "T_hs_hat_N_m", "theta_b_hat_rad", "residual_contact"):
        assert_allclose(loaded.series[name], memory.series[name].astype(float), rtol=1e-9, atol=1e-12)
    assert np.array_equal(loaded.series["mode_hat"], memory.series["mode_hat"].astype(str))


def test_report_runs_the_scenarios_itself(inputs, tmp_path):
    out = tmp_path / "self" / "report.html"
    result = runner.invoke(cli.app, ["report", str(inputs["gains"]), "--scenario", SCENARIO, "--duration-s", "1.5",
                                     "--out", str(out)])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    html = out.read_text(encoding="utf-8")
    assert "tip-in (noise, seed 0)" in html and "tip-in (nominal, no noise)" in html
    assert "No Monte Carlo folder was given" in html
    assert html.count(PNG_URI) >= 4
    # in-memory runs carry the band columns (verify's series): both bands are drawn, and the inputs
    alts = _alts(html)
    overview = [a for a in alts if a.startswith("tip-in (noise, seed 0): ")]
    assert overview and "certified band T̂_hs ± T_hs_band_N_m" in overview[0] and "3 T_hs_std_N_m" in overview[0]
    assert "T_m,ref (command, limited)" in overview[0] and "p_FW brake pressure (measured)" in overview[0]
    assert "Monte Carlo: not run" in result.stdout
    assert sorted(p.name for p in out.parent.iterdir()) == ["report.html", "report.md"]


def _assert_bad_input(result, out_root: Path) -> None:
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert not out_root.exists() or not any(out_root.rglob("*"))


@pytest.mark.parametrize("case", ["missing_gains", "not_yaml", "not_a_gain_file", "no_verification_json",
                                  "not_a_folder", "unknown_scenario_option", "unknown_scenario_in_json",
                                  "estimates_missing", "no_monte_carlo_json", "out_is_folder", "older_schema"])
def test_bad_input_is_one_line_and_no_file(case, inputs, tmp_path):
    out_root = tmp_path / "out"
    out = out_root / "report.html"
    gains = str(inputs["gains"])
    args = ["--verification", str(inputs["verification"])]
    if case == "missing_gains":
        gains = str(tmp_path / "nope.yaml")
    elif case == "not_yaml":
        (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
        gains = str(tmp_path / "bad.yaml")
    elif case == "not_a_gain_file":
        (tmp_path / "other.yaml").write_text("a: 1\n")
        gains = str(tmp_path / "other.yaml")
    elif case == "no_verification_json":
        (tmp_path / "empty").mkdir()
        args = ["--verification", str(tmp_path / "empty")]
    elif case == "not_a_folder":
        args = ["--verification", str(inputs["gains"])]
    elif case == "unknown_scenario_option":
        args = ["--scenario", "no-such-scenario"]
    elif case == "unknown_scenario_in_json":
        bad = tmp_path / "renamed"
        bad.mkdir()
        summary = json.loads((inputs["verification"] / "verification.json").read_text())
        summary["scenario"]["name"] = "no-such-scenario"
        (bad / "verification.json").write_text(json.dumps(summary))
        (bad / "estimates.csv").write_text((inputs["verification"] / "estimates.csv").read_text())
        args = ["--verification", str(bad)]
    elif case == "estimates_missing":
        bad = tmp_path / "json_only"
        bad.mkdir()
        (bad / "verification.json").write_text((inputs["verification"] / "verification.json").read_text())
        args = ["--verification", str(bad)]
    elif case == "no_monte_carlo_json":
        (tmp_path / "mc_empty").mkdir()
        args += ["--monte-carlo", str(tmp_path / "mc_empty")]
    elif case == "out_is_folder":
        out_root.mkdir()
        out = out_root
    elif case == "older_schema":
        text = inputs["gains"].read_text(encoding="utf-8")
        assert text.count(f"schema_version: {SCHEMA_VERSION}\n") == 1
        (tmp_path / "old.yaml").write_text(text.replace(f"schema_version: {SCHEMA_VERSION}\n", "schema_version: 1\n"))
        gains = str(tmp_path / "old.yaml")
    result = runner.invoke(cli.app, ["report", gains, *args, "--out", str(out)])
    _assert_bad_input(result, out_root)
    if case in ("no_verification_json", "unknown_scenario_in_json", "estimates_missing", "older_schema"):
        named = {"no_verification_json": "verification.json", "unknown_scenario_in_json": "no-such-scenario",
                 "estimates_missing": "estimates.csv", "older_schema": "schema 1: re-run synthesize"}[case]
        assert named in result.stderr


def test_typed_document_and_its_mapping_give_the_same_report():
    """The report reads the gain file through the typed schema; a plain mapping is validated into it first."""
    typed = GainDocument.from_dict(_doc(), "test gains")
    args = ("gains.yaml", [], [])
    from_typed = rp.build_report(typed, *args, generated_utc="2000-01-01 00:00:00 UTC")
    from_mapping = rp.build_report(_doc(), *args, generated_utc="2000-01-01 00:00:00 UTC")
    assert from_typed.html == from_mapping.html and from_typed.markdown == from_mapping.markdown
    assert from_typed.n_records == len(typed.certificates)
    broken = {**_doc(), "noise_radius": "wide"}
    with pytest.raises(GainFileError, match=r"gains\.yaml: noise_radius: expected a number"):
        rp.build_report(broken, *args)


def test_nothing_is_left_when_writing_fails(made, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    report = rp.Report(html="<html></html>", markdown="# r\n", headlines=(), n_records=0, n_hold=0, n_checks=0,
                       n_check_hold=0, monte_carlo=None)
    with pytest.raises(rp.ReportInputError):
        rp.write_report(blocker / "deeper" / "report.html", report)
    assert blocker.read_text() == "x" and not (blocker / "deeper").exists()
    with pytest.raises(rp.ReportInputError):
        rp.write_report(tmp_path / "summary.md", report)
    assert not (tmp_path / "summary.md").exists()


@pytest.mark.parametrize(("key", "unit"), [
    ("half_shaft_damping_N_m_s_per_rad", "N m s/rad"), ("half_shaft_stiffness_N_m_per_rad", "N m/rad"),
    ("load_rate_bound_N_m_per_s", "N m/s"), ("convergence_rate_per_s", "1/s"), ("omega_m_rad_s", "rad/s"),
    ("inertia_kg_m2", "kg m²"), ("air_density_kg_per_m3", "kg/m³"), ("slip_speed_floor_m_s", "m/s"),
    ("T_hs_N_m", "N m"), ("p_FW_noise_std_Pa", "Pa"), ("peak_power_W", "W"), ("sample_time_s", "s"),
    ("radius_m", "m"), ("backlash_half_gap_rad", "rad"), ("gear_ratio", "-"), ("noise_sigmas", "-"), ("B", "-"),
])
def test_units_from_key_names(key, unit):
    assert rp.unit_of(key) == unit


def test_number_formats():
    assert rp.fmt_number(66.163548) == "66.16"
    assert rp.fmt_number(None) == "-" and rp.fmt_number(True) == "yes" and rp.fmt_number(3) == "3"
    assert rp.fmt_ms(0.0027368) == "2.74 ms" and rp.fmt_ms(1.8537) == "1.854 s" and rp.fmt_ms(None) == "never"
    assert rp.fmt_percent(0.0643) == "6.43 %"


def test_compare_tables_are_included(tmp_path):
    """A folder written by `hybridcert compare` becomes a table in the report; a folder without compare.json is
    bad input."""
    from hybridcert.certificates.report import load_compare_dir

    folder = tmp_path / "cmp"
    folder.mkdir()
    rows = [{"estimator": "certified_observer", "identification_delay_worst_s": 0.0065,
             "identification_delay_mean_s": 0.004,
             "transitions_never_identified": 0, "T_hs_max_error_percent_of_peak": 6.43, "T_hs_rms_error_N_m": 3.62,
             "theta_b_max_error_rad": 0.0022, "mode_sequence_exact": True, "compute_us_per_sample": 11.0},
            {"estimator": "kf_contact", "identification_delay_worst_s": None, "identification_delay_mean_s": None,
             "transitions_never_identified": 2, "T_hs_max_error_percent_of_peak": 8.5, "T_hs_rms_error_N_m": 3.38,
             "theta_b_max_error_rad": 0.0358, "mode_sequence_exact": False, "compute_us_per_sample": 130.0}]
    (folder / "compare.json").write_text(json.dumps({"scenario": {"name": "tip-out", "settings": {}}, "noise": True,
                                                     "seed": 0,
                                                      "estimators": rows}))
    table = load_compare_dir(folder)
    assert table["title"] == "tip-out (noise seed 0)"
    assert [r[0] for r in table["rows"]] == ["certified_observer", "kf_contact"]
    assert table["rows"][0][1] == "6.5 ms" and table["rows"][1][7] == "no"
    with pytest.raises(ValueError, match=r"no compare\.json"):
        load_compare_dir(tmp_path)


def test_report_shows_not_judged_and_the_measured_monte_carlo_counts(made, inputs):
    """The tip-in run's decay records that no stay could fit are 'not judged' in the report and its summary; the
    Monte Carlo table has a not-judged column and the measured verdicts."""
    html = made["html"]
    not_judged = [c for c in _verified().certificates if c.certified and c.verdict == "not judged"]
    assert not_judged, [(c.id, c.verdict) for c in _verified().certificates]
    assert '<td class="verdict-not-judged">not judged</td>' in html
    assert "measured: holds / violated / not judged" in html
    md = made["out"].with_suffix(".md")
    text = md.read_text(encoding="utf-8") if md.exists() else made["stdout"]
    assert "not judged" in text
    summary = json.loads((inputs["mc"] / "monte_carlo.json").read_text())
    assert set(summary["measured_verdict_counts"]) == set(summary["verdict_counts"])
    assert summary["verdict_totals"].get("not judged", 0) == 4 * len(not_judged)


# ---------------------------------------------------------------------------------------------------------------
# the report an engineer mails: the first screen, the band drawn, the size and height budget

SIZE_BUDGET_BYTES = 4 * 1024 * 1024
"""The report must stay under 4 MB (a mail attachment)."""
HEIGHT_BUDGET_PX = 12_000
"""...and under 12 000 px tall at 1 400 px wide, estimated below without a browser."""
COLUMN_PX = 1184
"""The page's column at 1 400 px (``main``: 1 240 px less its padding): wider figures are scaled down to it."""
ROW_PX = 30
"""A generous height of a table row outside a collapsed ``<details>``."""


def _alts(html: str) -> list[str]:
    return [str(markupsafe.Markup(a).unescape()) for a in re.findall(r'<img [^>]*alt="([^"]*)"', html)]


def _png_size(uri: str) -> tuple[int, int]:
    """Width and height of a base64 PNG data URI (from its IHDR chunk)."""
    data = base64.b64decode(uri[len(PNG_URI):])
    assert data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _without_details(html: str) -> str:
    """The page as it opens: every ``<details>`` block (nested ones inside it) reduced to its summary."""
    out, depth, k = [], 0, 0
    for m in re.finditer(r"<details\b[^>]*>|</details>|<summary>.*?</summary>", html, flags=re.S):
        if depth == 0:
            out.append(html[k:m.start()])
        if m.group(0).startswith("<details"):
            depth += 1
        elif m.group(0) == "</details>":
            depth -= 1
        elif depth == 1:
            out.append(m.group(0))
        k = m.end()
    out.append(html[k:])
    return "".join(out)


def _visible_text(html: str) -> str:
    text = re.sub(r"data:image/png;base64,[^\"]+", "", html)
    text = re.sub(r"<style>.*?</style>", " ", text, flags=re.S)
    return re.sub(r"<[^>]+>", " ", text)


def test_report_fits_the_budget(made):
    """Size, figures and an estimate of the page's height as it opens (figures at their displayed size plus the
    rows of the tables not collapsed), with the verdict tables collapsed."""
    html = made["html"]
    assert made["out"].stat().st_size < SIZE_BUDGET_BYTES
    uris = re.findall(r'src="(data:image/png;base64,[^"]+)"', _without_details(html))
    transitions = len(_verified().transitions)
    # overview and zooms of the run, the comparison, the Monte Carlo histograms
    assert len(uris) == 1 + -(-transitions // 4) + 1 + 1, len(uris)
    figures_px = 0
    for uri in uris:
        width, height = _png_size(uri)
        assert width <= COLUMN_PX  # no figure forces a horizontal scroll at 1 280 px
        figures_px += height
    opened = _without_details(html)
    rows = opened.count("<tr")
    assert rows < 60, rows
    assert figures_px + ROW_PX * rows < HEIGHT_BUDGET_PX - 2_000, (figures_px, rows)  # room for the prose
    # the verdict tables, the transitions and the gain file's sections are collapsed
    for summary in ("verdicts of the ", "true transitions and their identification", "Verdicts over the runs",
                    "Certificates and independent re-check", "Plant and parameters"):
        assert re.search(r"<details[^>]*>\s*<summary>[^<]*(<span[^>]*>)?" + re.escape(summary), html), summary
    assert '<td class="verdict-' not in opened  # no verdict table outside a <details>


def test_the_first_screen(made):
    """At a glance: certificates, verdicts with requirements, the headline error, the band with its coverage and the
    std's calibration; no Python None anywhere in the prose."""
    html = made["html"]
    glance = html[html.index('id="summary"'):html.index('<nav class="toc">')]
    head = rp.headline(rp.scenario_from_result(_verified()))
    # the band the runtime output and the figures draw: over the parameter box
    band = _verified().metrics["robust_bounds"]["T_hs_error_N_m"]
    coverage = _verified().metrics["coverage"]
    n = len(_doc()["certificates"])
    for text in (f"{n} / {n} hold", "none stated", rp.fmt_percent(head.T_hs_max_error_fraction_of_peak),
                 f"{rp.fmt_number(band['certified'])} N m", f"{rp.fmt_number(band['measured_max'])} N m",
                 f"{100 * coverage['band_fraction_inside']:.4g} %", f"{100 * coverage['std3_fraction_inside']:.4g} %",
                 "median 3 std vs 99.7th percentile", "4 runs of tip-in", "p95"):
        assert text in glance, text
    assert not re.search(r"\bNone\b", _visible_text(html))


def test_the_band_and_the_inputs_are_drawn(made, inputs):
    """The overview names what it draws in its alt text: the inputs (simulated again), T_hs in its certified band
    and the 3-std band; the band appears exactly when the estimates file has its columns."""
    html = made["html"]
    header = (inputs["verification"] / "estimates.csv").read_text().split("\n", 1)[0].split(",")
    overview = next(a for a in _alts(html) if a.startswith("tip-in (noise, seed 0): "))
    assert ("T_hs_band_N_m" in overview) == ("T_hs_band_N_m" in header)
    assert ("3 T_hs_std_N_m" in overview) == ("T_hs_std_N_m" in header)
    assert "T_m (measured)" in overview and "θ̂_b estimate" in overview and "σ contact" in overview
    assert "re-simulated T_hs equals estimates.csv" in html
    compare = next(a for a in _alts(html) if a.startswith("compare: "))
    for name in ("certified observer (this gain file)", "IMM over per-mode Kalman filters",
                 "Kalman filter ignoring the backlash"):
        assert name in compare, name
    assert "its T_hs errors equal those of compare.json" in html


def test_the_band_in_the_figure_data():
    """The certified band is drawn as T_hs^ +- T_hs_band_N_m and the 3-std band as T_hs^ +- 3 T_hs_std_N_m, each
    legend at least 9 pt."""
    from hybridcert.certificates.report import figures

    data = rp.scenario_from_result(_verified())
    s = data.series
    fig = figures.overview_figure(data, 0.02)
    fills = {c.get_label(): c for ax in fig.axes for c in ax.collections if c.get_label().startswith(("certified",
                                                                                                       "T̂_hs ±"))}
    band, std = fills["certified band T̂_hs ± T_hs_band_N_m"], fills["T̂_hs ± 3 T_hs_std_N_m"]
    for fill, half in ((band, s["T_hs_band_N_m"]), (std, 3 * s["T_hs_std_N_m"])):
        y = np.concatenate([p.vertices[:, 1] for p in fill.get_paths()])
        assert_allclose(y.max(), np.max(s["T_hs_hat_N_m"] + half), rtol=1e-9)
        assert_allclose(y.min(), np.min(s["T_hs_hat_N_m"] - half), rtol=1e-9)
    for drawn in (fig, *figures.transition_figures(data)):
        legends = [ax.get_legend() for ax in drawn.axes] + list(drawn.legends)
        sizes = [t.get_fontsize() for lg in legends if lg is not None for t in lg.get_texts()]
        assert sizes and min(sizes) >= 9.0


def test_inputs_that_do_not_match_the_run_are_not_drawn():
    """A verification whose truth the re-simulation does not reproduce keeps its report, without the inputs."""
    from hybridcert.certificates.report import rerun

    data = rp.scenario_from_result(_verified())
    doc = GainDocument.from_dict(_doc(), "gains")
    again = rerun.measured_inputs(data, doc)
    assert again.inputs is not None and set(again.inputs) == set(rp.inputs.INPUT_COLUMNS)
    changed = {**data.series, "T_hs_N_m": data.series["T_hs_N_m"] + 0.5}
    bad = rerun.measured_inputs(dataclasses.replace(data, series=changed), doc)
    assert bad.inputs is None and "differs from estimates.csv by up to 0.5 N m" in bad.inputs_note
    other = json.loads(json.dumps(data.summary))
    other["gain_file"]["plant_parameters_sha256"] = "0" * 64
    unknown = rerun.measured_inputs(dataclasses.replace(data, summary=other), doc)
    assert unknown.inputs is None and "not the gain file's car" in unknown.inputs_note


def test_a_verification_of_another_gain_file_is_refused(inputs, tmp_path):
    """A folder naming its gain file (as ``hybridcert verify`` writes it) is refused for another one, before
    anything runs."""
    import hashlib

    folder = tmp_path / "v"
    folder.mkdir()
    summary = json.loads((inputs["verification"] / "verification.json").read_text())
    summary["gain_file_sha256"] = hashlib.sha256(inputs["gains"].read_bytes()).hexdigest()
    (folder / "verification.json").write_text(json.dumps(summary))
    (folder / "estimates.csv").write_text((inputs["verification"] / "estimates.csv").read_text())
    other = tmp_path / "other.yaml"
    other.write_bytes(inputs["gains"].read_bytes() + b"# edited\n")
    out = tmp_path / "r" / "report.html"
    result = runner.invoke(cli.app, ["report", str(other), "--verification", str(folder), "--out", str(out)])
    _assert_bad_input(result, tmp_path / "r")
    assert "was written for another gain file" in result.stderr and str(folder / "verification.json") in result.stderr
    own = runner.invoke(cli.app, ["report", str(inputs["gains"]), "--verification", str(folder), "--out", str(out)])
    assert own.exit_code == 0, own.output
