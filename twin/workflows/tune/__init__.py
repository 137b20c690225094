"""hevtwin tune: solver settings against a fine reference, and the live tuning page."""
