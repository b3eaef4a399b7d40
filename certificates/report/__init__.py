"""The report (docs/design.md §6 ``report``): one self-contained HTML file an engineer can mail, and a Markdown summary.

The report gathers, for one gain file: the plant and its parameters, the design spec, the structural analysis, the
certificate records with an independent re-check (:func:`certificates.check.check_gain_file`), the verification of
one or more scenarios (:mod:`certificates.verification.verify`, run in memory or loaded from folders written by
:func:`~.verify.write_verification`), optionally a Monte Carlo summary (a folder written by
``hybridcert verify ... --monte-carlo N``) and compare tables (folders written by ``hybridcert compare``). Figures
are matplotlib PNGs on an Agg canvas, embedded as base64 ``data:`` URIs; the page has no external asset.

Everything here works on plain data (the JSON a verification folder holds and the columns of its estimates CSV),
so a report made from saved folders is the same as one made from in-memory results.

Modules
-------
inputs
    Reading verification, Monte Carlo and compare folders and ``estimates.csv``; :class:`ReportInputError`.
figures
    Every matplotlib figure: the report's and the simulated trajectories of ``hybridcert simulate``.
sections
    The report's sections and tables as plain data; the :class:`Headline` of a verification.
rendering
    The Jinja2 templates (``templates/``), :func:`build_report` and :func:`write_report`.
formatting
    Numbers, durations, percentages and units as text.
"""

from hybridcert.certificates.report.formatting import fmt_ms, fmt_number, fmt_percent, unit_of
from hybridcert.certificates.report.inputs import (
    MonteCarloData,
    ReportInputError,
    ScenarioData,
    load_compare_dir,
    load_monte_carlo_dir,
    load_verification_dir,
    read_estimates_csv,
    scenario_from_result,
)
from hybridcert.certificates.report.rendering import Report, build_report, markdown_path, write_report
from hybridcert.certificates.report.sections import Headline, headline

__all__ = [
    "Headline",
    "MonteCarloData",
    "Report",
    "ReportInputError",
    "ScenarioData",
    "build_report",
    "fmt_ms",
    "fmt_number",
    "fmt_percent",
    "headline",
    "load_compare_dir",
    "load_monte_carlo_dir",
    "load_verification_dir",
    "markdown_path",
    "read_estimates_csv",
    "scenario_from_result",
    "unit_of",
    "write_report",
]
