"""Workflows built on the model core (twin.api and the core modules): one folder per command.

The core never imports from here. The command line (cli.py) collects one subcommand per workflow.
"""
