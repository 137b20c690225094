"""``hevtwin modes``: the driveline's modes along the start and a Campbell diagram of the crank."""
