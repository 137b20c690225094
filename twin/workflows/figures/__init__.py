"""Report figures drawn outside the command line (python -m twin.workflows.figures.<name>)."""
