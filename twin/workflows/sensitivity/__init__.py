"""hevtwin sensitivity: Morris screening and Sobol\x27 indices of the start indexes (SALib)."""
