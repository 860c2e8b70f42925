"""One flight analysed, pure numerics on a Flight: cutting it into pulses, impacts,
contacts and phases (`segment`), the estimates per pulse and per flight (`estimate`),
the material (`classify`), and the whole flight's analysis (`analyze`). Nothing from
io, viz, report or the CLI (tests/test_layers.py checks it)."""
