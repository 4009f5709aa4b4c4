"""Diagram -> Plan -> step: the signal buffer, the interpreted and compiled step loops, numba.

Imports the diagram layer only; it knows nothing of logging (a loop hands each step
to a sink) or of the CLI.
"""
