"""``python -m dyngrasp``: the same as the ``dyngrasp`` command."""

import sys

from .app.cli import main

if __name__ == "__main__":
    sys.exit(main())
