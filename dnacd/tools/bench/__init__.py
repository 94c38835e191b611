"""``dnacd bench``: benchmarks that print their figures (docs/bench.md).

- ``dnacd bench latency --rate HZ --duration S [--reference echo|naive|echo,naive|none]
  [--telemetry off|save] [--controller dnac] [--json FILE]``: the bench vehicle
  (:mod:`.vehicle`) against the real daemon and the references, one after the
  other in one run; figures and ratios.
- ``dnacd bench sweep [--duration S] [--rates 200,500,1000,2000] [--json FILE]``:
  every rate, telemetry off and save, with the echo and naive references; one
  table, and the issue's targets checked against the figures.
- ``dnacd bench step [--steps N]``: each controller's step time alone
  (dnacd/tools/bench/controller_step.py).

Importing this package is cheap (no torch, no numpy).
"""

from __future__ import annotations

from dnacd.tools.bench.cli import add_arguments, main

__all__ = ["add_arguments", "main"]
