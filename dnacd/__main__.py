"""``python -m dnacd``: the dnacd command line (dnacd.cli.main)."""

import sys

from dnacd.cli import main

if __name__ == "__main__":
    sys.exit(main())
