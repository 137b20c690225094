"""hevtwin run: simulate one scenario and write a results folder (twin.api.run)."""
