"""``python -m dnacd``: the dnacd command line (dnacd.service.cli.main)."""

import sys

from dnacd.service.cli import main

if __name__ == "__main__":
    sys.exit(main())
