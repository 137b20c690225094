"""The parts of the crank-angle-resolved cylinder engine (the engine class: bodies/engine_cylinder.py)."""
