"""hevtwin validate: verification, calibration targets and the regression reference."""
