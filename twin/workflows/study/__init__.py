"""hevtwin study: sweeps and variants of a scenario into a results table and a report."""
