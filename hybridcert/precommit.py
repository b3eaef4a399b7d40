"""The pre-commit hook of ``.pre-commit-hooks.yaml``: ``hybridcert check`` on every gain file given.

``python -m hybridcert.precommit [--params FILE] [--junit FILE.xml] GAINS.yaml...`` runs ``hybridcert check`` once
per gain file (the check command takes one), with the options before the files passed to each; with ``--junit``,
each file's XML goes beside the given name as ``<stem>-<gain file stem>.xml``. The exit code is the worst of the
checks': 0 all hold, 1 a record or consistency check fails, 2 a file is bad input.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

OPTIONS_WITH_VALUE = ("--params", "--junit")


def split_arguments(argv: Sequence[str]) -> tuple[dict[str, str], list[str]]:
    """(options with their values, gain files) of the hook's command line."""
    options: dict[str, str] = {}
    files: list[str] = []
    args = list(argv)
    k = 0
    while k < len(args):
        arg = args[k]
        name, eq, value = arg.partition("=")
        if name in OPTIONS_WITH_VALUE:
            if not eq:
                if k + 1 >= len(args):
                    raise SystemExit(f"error: {name} needs a value")
                value = args[k + 1]
                k += 1
            options[name] = value
        else:
            files.append(arg)
        k += 1
    return options, files


def main(argv: Sequence[str] | None = None) -> int:
    options, files = split_arguments(sys.argv[1:] if argv is None else argv)
    status = 0
    for gain_file in files:
        command = [sys.executable, "-m", "hybridcert", "check", gain_file]
        if "--params" in options:
            command += ["--params", options["--params"]]
        if "--junit" in options:
            junit = Path(options["--junit"])
            command += ["--junit", str(junit.with_name(f"{junit.stem}-{Path(gain_file).stem}.xml"))]
        status = max(status, subprocess.call(command))
    return status


if __name__ == "__main__":
    raise SystemExit(main())
