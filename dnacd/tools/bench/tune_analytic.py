"""Same-budget gain sweep of every adaptive controller on the analytic
autopilot-like plant (tests/control/plants.py: x_ddot = PID + b (u + Delta)).

Run: python -m dnacd.tools.bench.tune_analytic
Each controller gets the same budget: its adaptation gain over the same five
values spanning 2 decades around its default, everything else at defaults. Prints
the RMS tracking error [rad] per gain and the best. This chooses nothing for
sim_link (the evaluation sweeps there); it shows the defaults are not
cherry-picked against the baselines.
"""

from __future__ import annotations


# The analytic plants are the test suite's (tests/control/plants.py): run from a checkout.
from tests.control.plants import run_second_order  # noqa: E402

from dnacd.training.build import build_controller  # noqa: E402

SWEEPS = {
    "mrac": ("gamma", [0.2, 0.6, 2.0, 6.0, 20.0]),
    "dmrac": ("gamma", [0.2, 0.6, 2.0, 6.0, 20.0]),
    "dnac": ("gamma_w", [1.0, 3.0, 10.0, 30.0, 100.0]),
}


def main() -> None:
    base = run_second_order(build_controller("none"))
    print(f"none: rms {base:.4f} rad")
    for name, (key, values) in SWEEPS.items():
        row = []
        for v in values:
            params = {key: v}
            if name != "mrac":
                params["trainer"] = "inline"
            c = build_controller(name, params, seed=1)
            row.append((run_second_order(c), v))
            c.close()
        best = min(row)
        cells = "  ".join(f"{key}={v:g}: {r:.4f}" for r, v in row)
        print(f"{name}: {cells}  -> best {key}={best[1]:g} ({best[0]:.4f} rad, {100 * (1 - best[0] / base):.0f}% below none)")


if __name__ == "__main__":
    main()
