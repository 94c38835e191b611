"""Start a real ``dnacd run`` process on a udpin link, for the long-run
commands (fuzz, soak) that play the vehicle against it.

Contract: :func:`start_udpin_daemon` writes nothing but the log, starts
``python -m dnacd run --config CONFIG`` with stderr to ``log_path``, and
returns ``(process, (host, port))`` once the daemon printed the link it bound
(``DNACD LINK udpin:HOST:PORT``); if it exits or prints anything else first, it
is killed and ``RuntimeError`` carries the tail of its log.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def start_udpin_daemon(config: Path, log_path: Path) -> tuple[subprocess.Popen, tuple[str, int]]:
    with open(log_path, "w") as log:  # the child keeps its own copy of the fd
        proc = subprocess.Popen([sys.executable, "-m", "dnacd", "run", "--config", str(config)],
                                stdout=subprocess.PIPE, stderr=log, text=True)
    line = proc.stdout.readline()
    if not line.startswith("DNACD LINK udpin:"):
        proc.kill()
        proc.wait()
        raise RuntimeError(f"daemon did not start ({log_path}): {Path(log_path).read_text()[-2000:]}")
    host, port = line.split()[2].split(":")[1:3]
    return proc, (host, int(port))
