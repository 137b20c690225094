"""hevtwin optimize: the start settings by a multi-objective search (Optuna)."""
