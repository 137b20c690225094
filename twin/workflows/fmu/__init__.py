"""``hevtwin fmu``: the twin as an FMI 2.0 co-simulation FMU (pythonfmu; the importer needs
Python with hevtwin installed). slave.py is the slave class, build.py packages it with the
resolved scenario, cli.py is the subcommand."""
