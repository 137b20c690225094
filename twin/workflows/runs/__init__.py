"""The batch engine of hevtwin study, sensitivity and optimize: runs expanded by each command are
executed into one results table (batch), shown with a progress bar (progress), read back with a
damage scan (table), reported (doc); local or Dask executors, the folder lock, factor spaces and
analytic stand-ins for tests."""
