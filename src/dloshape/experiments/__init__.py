"""The paper's experiments as named presets, run by ``dloshape reproduce``."""
