"""``hybridcert codegen``: the observer's step as C99 source from a gain file (registers itself on the app).

Writes ``hybridcert_observer.h`` and ``hybridcert_observer.c`` (:mod:`observer.codegen`): a state struct, the
measurements and the estimate, no dynamic memory, constants as ``static const``. Needs only the gain file and numpy.
"""

from __future__ import annotations

from typing import Annotated

import typer

from hybridcert.base import HybridcertInputError
from hybridcert.cli import EXIT_BAD_INPUT, _choice, _fail, _user_errors, app, staged_outputs
from hybridcert.options import GainFileArgument, OutDirOption


@app.command()
def codegen(
    gain_file: GainFileArgument,
    out: OutDirOption,
    real: Annotated[
        str, typer.Option("--real", metavar="float|double", help="The C real type of the generated step.")
    ] = "double",
) -> None:
    """Generate the observer's step in C99 (hybridcert_observer.h/.c) from a gain file, written to DIR."""
    from hybridcert.observer.codegen import REAL_TYPES, generate
    from hybridcert.observer.gainfile import GainFileError, read_gain_document
    from hybridcert.observer.packed import pack
    from hybridcert.observer.runtime import ObserverOptions

    with _user_errors():
        try:
            real_type = _choice(real, REAL_TYPES, "--real")
            if out.exists() and not out.is_dir():
                raise HybridcertInputError(f"{out}: --out must be a folder")
            files = generate(pack(read_gain_document(gain_file), ObserverOptions()), real=real_type)
            with staged_outputs(out) as stage:
                for name, text in files.items():
                    stage(name).write_text(text, encoding="utf-8")
        except (GainFileError, ValueError) as err:
            raise _fail(str(err), EXIT_BAD_INPUT) from None
    for name in files:
        typer.echo(f"wrote {out / name}")
    typer.echo(f"compile: gcc -std=c99 -O2 -c {out / 'hybridcert_observer.c'} (link with -lm)")
