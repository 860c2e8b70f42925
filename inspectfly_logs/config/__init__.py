"""What the user configures: the vehicle file (`vehicle`: its parameter schema and how
it is found and read) and the material library (`materials`, `materials.toml`)."""
