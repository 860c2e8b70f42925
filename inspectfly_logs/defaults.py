"""Defaults shared by the analysis, the simulator's truth and the CLI (no imports, so
that `inspectfly --help` stays quick)."""

BOUNCE_GAP_S = 0.05  # pulses no more than this apart are one impact (contract.md's --bounce-gap)
