"""The hybrid controller replayed offline over a log's signals, and the what-if flight
in the simulator (`replay`)."""
