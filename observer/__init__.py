"""The runtime hybrid-state observer: numpy only, built from a gain file (no casadi, no cvxpy).

It runs exactly the discrete-time update the gain file certifies, at its sample time: the bank of deviation
generators (paper Eq. 12) on each mode's observable subspace, the indicators (Eq. 13) with the certified sigma,
the automaton that tells the contact sides apart, and the continuous-state observer (Eq. 20) switching its gain
with the identified mode, with the reset T_hs^ := 0 in the traverse and theta_b^ integrated from the side it left.
"""
