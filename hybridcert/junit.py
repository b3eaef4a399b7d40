"""JUnit XML of ``hybridcert check``: one test case per certificate record and per consistency check.

A CI server (GitHub Actions, GitLab, Jenkins) shows each guarantee of a gain file as its own test: the record
``decay/detection/discrete/traverse`` passes or fails by name, and a failure's message is the inequality with its
numbers, e.g. ``lhs <= rhs - tolerance: 1.02 <= 0.98 - 1e-09 fails (margin -0.04)``.

Only the standard library and the results of :func:`hybridcert.certificates.check.check_gain_file` are used (the
check command stays numpy-only). The file is written atomically.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hybridcert.base import HybridcertInputError, atomic_write

if TYPE_CHECKING:
    from hybridcert.certificates.check import CheckResult
    from hybridcert.observer.gainfile import GainDocument

RECORD_SUITE = "certificate records"
CONSISTENCY_SUITE = "consistency checks"


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, as hex."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _number(value: float) -> str:
    return f"{value:.6g}" if math.isfinite(value) else str(value)


def inequality_text(result: CheckResult, tolerance: float | None) -> str:
    """The checked inequality with its numbers: ``lhs <= rhs[ - tolerance]: <lhs> <= <rhs>[ - <tol>] holds|fails
    (margin <rhs - lhs>)``."""
    verdict = "holds" if result.holds else "fails"
    if tolerance:
        return (f"lhs <= rhs - tolerance: {_number(result.lhs)} <= {_number(result.rhs)} - {_number(tolerance)} "
                f"{verdict} (margin {_number(result.margin)})")
    return f"lhs <= rhs: {_number(result.lhs)} <= {_number(result.rhs)} {verdict} (margin {_number(result.margin)})"


def check_junit_tree(gain_file: str | Path, doc: GainDocument, results: Sequence[CheckResult],
                     params_file: str | Path | None = None) -> ET.ElementTree:
    """The JUnit document of a check: a ``testsuite`` of the records and one of the consistency checks.

    Each :class:`~hybridcert.certificates.check.CheckResult` is a ``testcase`` named by its id (classname
    ``hybridcert.check.<kind>``); a failed one has a ``failure`` whose message is :func:`inequality_text` and
    whose text is the check's note. A record's tolerance is read from the gain file (the result does not carry
    it).
    """
    records = {r.id: r for r in doc.certificates}
    suites = {RECORD_SUITE: [r for r in results if r.id in records],
              CONSISTENCY_SUITE: [r for r in results if r.id not in records]}
    failures = sum(1 for r in results if not r.holds)
    root = ET.Element("testsuites", name=f"hybridcert check {gain_file}", tests=str(len(results)),
                      failures=str(failures), errors="0")
    sha = file_sha256(gain_file)
    for name, members in suites.items():
        suite = ET.SubElement(root, "testsuite", name=name, tests=str(len(members)),
                              failures=str(sum(1 for r in members if not r.holds)), errors="0", skipped="0",
                              time="0")
        props = ET.SubElement(suite, "properties")
        ET.SubElement(props, "property", name="gain_file", value=str(gain_file))
        ET.SubElement(props, "property", name="gain_file_sha256", value=sha)
        ET.SubElement(props, "property", name="parameters",
                      value=str(params_file) if params_file is not None else "the gain file's own")
        for r in members:
            record = records.get(r.id)
            case = ET.SubElement(suite, "testcase", name=r.id, classname=f"hybridcert.check.{r.kind}", time="0")
            tolerance = record.tolerance if record is not None else None
            statement = record.statement if record is not None else ""
            if not r.holds:
                failure = ET.SubElement(case, "failure", message=inequality_text(r, tolerance), type="CheckFailed")
                failure.text = "\n".join(t for t in (statement, r.note) if t)
            else:
                out = ET.SubElement(case, "system-out")
                out.text = "\n".join(t for t in (inequality_text(r, tolerance), statement) if t)
    ET.indent(root)
    return ET.ElementTree(root)


def write_check_junit(path: str | Path, gain_file: str | Path, doc: GainDocument, results: Sequence[CheckResult],
                      params_file: str | Path | None = None) -> Path:
    """Write :func:`check_junit_tree` to ``path`` atomically.

    Raises
    ------
    HybridcertInputError
        The file cannot be written.
    """
    path = Path(path)
    tree = check_junit_tree(gain_file, doc, results, params_file)
    text: Any = ET.tostring(tree.getroot(), encoding="unicode", xml_declaration=True)
    try:
        with atomic_write(path, encoding="utf-8") as handle:
            handle.write(text + "\n")
    except OSError as err:
        raise HybridcertInputError(f"{path}: cannot write --junit ({err.strerror or err})") from None
    return path
