"""Calibration of sim_link's disturbances against the paper's PID figures.

    python -m dnacd.tools.bench.sim_calibration [SCENARIO ...] [--duration S] [--skip S] [--oracle] [--plot FILE.png] [--json]

The same as ``python -m sim_link.calibrate`` (see sim_link/calibrate.py and
docs/sim_link.md, "Calibration").
"""

from __future__ import annotations

import argparse
import sys


from sim_link import calibrate

if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m dnacd.tools.bench.sim_calibration", description=calibrate.__doc__.split("\n\n")[0])
    calibrate.add_arguments(ap)
    sys.exit(calibrate.main(ap.parse_args()))
