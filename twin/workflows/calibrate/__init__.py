"""hevtwin calibrate: fit the uncertain parameters of scenarios/data/calibration.toml."""
