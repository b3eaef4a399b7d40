"""Observer synthesis (docs/design.md §1, §4, §5): the structural analysis of the per-mode models (PBH observability and
detectability, Kalman observable decomposition, modes that residuals cannot tell apart, the nominal scaling in which
every inequality is stated), the LMI/SDP problems that design the detection and estimation gains, and the writer of
the gain file; it depends on ``models`` and ``certificates`` and on nothing above them.
"""
