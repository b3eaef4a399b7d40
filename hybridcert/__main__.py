"""``python -m hybridcert``: the same program as the ``hybridcert`` console script."""

from __future__ import annotations

from hybridcert.cli import main

if __name__ == "__main__":
    main()
