"""One flight analysed, pure numerics on a Flight: cutting it into pulses, impacts,
contacts and phases (`segment`), the whole-pulse fit (`pulse_fit`) and the velocity's
(`velocity_fit`), the estimates per pulse and per flight with their intervals
(`estimate`, `uncertainty`), the contact's steady force (`contact_metrics`), the
material (`classify`), and the whole flight's analysis (`analyze`). Imports run one way,
`pulse_fit` → `velocity_fit` → `estimate` → `analyze`; nothing from io, viz, report or
the CLI (tests/test_layers.py checks both)."""
