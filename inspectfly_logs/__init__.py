"""inspectfly: flight-log analysis for aerial manipulators that touch surfaces."""

__version__ = "0.1.0"
