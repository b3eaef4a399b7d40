"""The guarantees of a gain file: the mathematics of its certificates, and two sub-packages that simulate and draw.

The mathematics imports numpy and scipy only (no cvxpy, no CasADi, no matplotlib, no Jinja2): :mod:`.bounds` (the
bound formulas), :mod:`.records` (the certificate records), :mod:`.check` (their independent re-check) and
:mod:`.closed_form` (the per-mode models in observer coordinates, written out); an import-linter contract in
``pyproject.toml`` keeps it so. :mod:`.check` reads the gain file through its typed schema,
:mod:`hybridcert.observer.gainfile` (numpy and PyYAML), the one module that reads and writes gain files.
With these, ``hybridcert check`` re-checks a gain file without a solver.

Sub-packages
------------
verification
    Judges each certificate on simulated runs (plant, sensors, runtime observer), Monte Carlo and baselines: it
    needs the CasADi plant.
report
    Draws and writes the HTML report and its Markdown summary (matplotlib figures, Jinja2 templates), and the
    trajectory figures of ``hybridcert simulate``.
"""
