"""``hevtwin fmu``: the twin as an FMI 2.0 or 3.0 co-simulation FMU (pythonfmu, pythonfmu3; the
importer needs Python with hevtwin installed). slave.py is the slave class (slave3.py its FMI 3.0
form), native.py what it does for pythonfmu's binary wrapper, build.py packages it with the
resolved scenario, cli.py is the subcommand."""
