"""hevtwin compare and hevtwin calibrate --trace: the twin against a measured engine start.

recording (CSV and ASAM MDF 4, the channel map, units, the recording's effects), align (the
start event, the window, one grid), fit (least squares of the weighted residuals, the
identifiability table), report (the output folder and the overlay figures), make_recording (a
synthetic recording of the twin at hidden data values, for tests and docs/trace.md)."""
