"""Crop layouts shipped with fourws (one TOML file per layout)."""
