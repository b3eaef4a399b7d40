"""Plant physics of the EV powertrain: parameters, symbolic CasADi plant, hybrid automaton, per-mode models,
scenarios, the plant simulator and its sensor model.

This is the bottom layer of hybridcert: it imports nothing else of ours, and it is the only package that imports
CasADi.
"""
