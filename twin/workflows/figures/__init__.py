"""Report figures drawn outside the command line (python -m twin.workflows.figures.<name>)."""
from __future__ import annotations

import sys
from typing import Callable

from twin.errors import HevtwinError


def run_script(name: str, main: Callable[[], int]) -> int:
    """A figure script's entry point: bad input (a HevtwinError: a scenario key, an output file
    that is not ours) ends with one line naming it and exit code 2, as the command line does."""
    try:
        return main()
    except HevtwinError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
