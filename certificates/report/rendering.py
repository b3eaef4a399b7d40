"""The report rendered and written: the Jinja2 templates (``templates/``) filled with :func:`~.sections.report_context`.

The HTML page is self-contained (figures as ``data:`` URIs, no external asset) and autoescaped; the Markdown summary
goes beside it with the same stem. Both are written atomically, both or neither.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hybridcert.base import atomic_write, missing_folders, remove_folders
from hybridcert.certificates.report.formatting import fmt_ms, fmt_number, fmt_percent, unit_of
from hybridcert.certificates.report.inputs import ReportInputError
from hybridcert.certificates.report.sections import Headline, report_context

if TYPE_CHECKING:
    import jinja2

    from hybridcert.certificates.check import CheckResult
    from hybridcert.certificates.report.inputs import MonteCarloData, ScenarioData
    from hybridcert.observer.gainfile import GainDocument

TEMPLATES_PACKAGE = "hybridcert.certificates.report"
"""The package whose ``templates/`` folder holds ``report.html.j2`` and ``report.md.j2``."""


@dataclass(frozen=True)
class Report:
    """The rendered report: HTML and Markdown texts and the headlines the terminal summary prints."""

    html: str
    markdown: str
    headlines: tuple[Headline, ...]
    n_records: int
    n_hold: int
    n_checks: int
    n_check_hold: int
    monte_carlo: dict[str, Any] | None


def _environment(autoescape: bool) -> jinja2.Environment:
    """The templates' environment: strict about undefined names, with the number, ms, percent and unit filters."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader(TEMPLATES_PACKAGE, "templates"), autoescape=autoescape,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                             keep_trailing_newline=True)
    env.filters["num"] = fmt_number
    env.filters["ms"] = fmt_ms
    env.filters["percent"] = fmt_percent
    env.filters["unit"] = unit_of
    return env


def build_report(doc: GainDocument | Mapping[str, Any], gain_file: str, scenarios: Sequence[ScenarioData],
                 checks: Sequence[CheckResult], monte_carlo: MonteCarloData | None = None,
                 generated_utc: str | None = None, comparisons: Sequence[dict[str, Any] | Future] = (),
                 executor: Executor | None = None) -> Report:
    """Render the HTML report and the Markdown summary.

    Parameters
    ----------
    doc
        The gain file (:func:`~hybridcert.observer.gainfile.read_gain_document`), or its plain mapping.
    gain_file
        Its path or name, as shown in the report.
    scenarios
        The verifications to show, in order.
    checks
        The independent re-check of ``doc`` (:func:`certificates.check.check_gain_file`).
    monte_carlo
        A Monte Carlo folder's data, or None (the report then says it was not run).
    generated_utc
        Time stamp shown in the report (default: now).
    comparisons
        Compare tables (:func:`~.inputs.load_compare_dir`), in order, or futures of them
        (:func:`~.sections.report_context`).
    executor
        Where the figures are drawn, several at once; None: one after the other, here.

    Returns
    -------
    Report

    Raises
    ------
    GainFileError
        ``doc`` is a mapping that is not a valid gain file of the current schema.
    """
    context = report_context(doc, gain_file, scenarios, checks, monte_carlo, generated_utc, comparisons, executor)
    html = _environment(True).get_template("report.html.j2").render(**context)
    markdown = _environment(False).get_template("report.md.j2").render(**context)
    certs = context["certificates"]
    return Report(html=html, markdown=markdown, headlines=tuple(context["headlines"]),
                  n_records=certs["n_records"], n_hold=certs["n_hold"], n_checks=certs["n_checks"],
                  n_check_hold=certs["n_check_hold"], monte_carlo=context["monte_carlo"])


def markdown_path(html_path: str | Path) -> Path:
    """Where the Markdown summary goes: beside the HTML file, same stem (``report.html`` -> ``report.md``)."""
    return Path(html_path).with_suffix(".md")


def write_report(html_path: str | Path, report: Report) -> tuple[Path, Path]:
    """Write the HTML report and its Markdown summary (:func:`markdown_path`), both or neither, atomically.

    Returns
    -------
    (Path, Path)
        The HTML and Markdown paths.

    Raises
    ------
    ReportInputError
        The path is a folder, ends in ``.md``, or cannot be written (folders this call created are removed).
    """
    html_path = Path(html_path)
    md_path = markdown_path(html_path)
    if html_path.is_dir():
        raise ReportInputError(f"{html_path}: --out must be a file (e.g. report.html), not a folder")
    if md_path == html_path:
        raise ReportInputError(f"{html_path}: --out must not end in .md (the Markdown summary goes beside it)")
    if md_path.is_dir():
        raise ReportInputError(f"{md_path}: is a folder (the Markdown summary goes there)")
    folder = html_path.parent
    created = missing_folders(folder)
    try:
        with atomic_write(html_path, encoding="utf-8") as fh, atomic_write(md_path, encoding="utf-8") as fm:
            fh.write(report.html)
            fm.write(report.markdown)
    except OSError as err:
        remove_folders(created)
        raise ReportInputError(f"{html_path}: cannot write the report ({err.strerror or err})") from None
    return html_path, md_path
