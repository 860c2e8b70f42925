"""Pure physics: the contact model (`contact`), the exact motion of an axis
(`dynamics`) and the hybrid controller with its allocation (`control`). No I/O, and
nothing from io, viz, report or the CLI (tests/test_layers.py checks it)."""
