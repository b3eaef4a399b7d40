"""The mathematics of guarantees: certificate records, bound formulas and their independent numpy re-check.

Imports numpy and scipy only (no cvxpy, no CasADi): ``hybridcert check`` runs on this package alone.
"""
