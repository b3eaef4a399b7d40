"""Simulation-based verification: run the plant, its sensors and the runtime observer, and judge every certificate.

:mod:`.verify` gives each certificate of a gain file its verdict on one run, :mod:`.metrics` the headline errors,
:mod:`.montecarlo` the perturbed runs (process pool or Dask), :mod:`.baselines` the usual estimators on the same runs.
Unlike the mathematics in :mod:`hybridcert.certificates`, this sub-package simulates: it needs the CasADi plant.
"""
