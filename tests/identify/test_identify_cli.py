"""`dnacd identify` without a link: --help, a bad amplitude named, --from-csv on
a synthetic record (writes a config the daemon loads; refuses a miswired one)."""

from __future__ import annotations

import numpy as np
import pytest

from dnacd import config as config_mod
from dnacd.service import cli
from dnacd.tools.identify import write_csv
from tests.identify.synth import closed_loop


def _csv(path, **kw):
    t, x, xd, tgt, u, o = closed_loop(seconds=7.0, **kw)
    write_csv(str(path), np.column_stack([t, x, xd, tgt, u, o]))
    return path


def test_help_names_the_options(capsys):
    assert cli.main(["identify", "--help"]) == 0
    out = capsys.readouterr().out
    assert all(o in out for o in ("--amplitude", "--from-csv", "--out", "--record"))


def test_an_amplitude_out_of_range_is_named(tmp_path, capsys):
    assert cli.main(["identify", "--amplitude", "0.5", "--from-csv", str(tmp_path / "none.csv")]) == 2
    assert "controller.excite.amplitude" in capsys.readouterr().err


def test_from_csv_writes_a_starting_config(tmp_path, capsys):
    out = tmp_path / "start.toml"
    assert cli.main(["identify", "--from-csv", str(_csv(tmp_path / "r.csv")), "--out", str(out)]) == 0
    cfg = config_mod.load_config(str(out))
    assert (cfg.controller.name, cfg.controller.authority) == ("dnac2", 0.05)
    assert cfg.params_for("dnac2")["g_hat"] == pytest.approx(254.6, rel=0.02)
    assert "checks:" in capsys.readouterr().out


def test_from_csv_refuses_a_flipped_offset_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "start.toml"
    rec = _csv(tmp_path / "r.csv", wiring=((1.0, 0.0), (0.0, -1.0)))
    assert cli.main(["identify", "--from-csv", str(rec), "--out", str(out)]) == 1
    assert not out.exists()
    io = capsys.readouterr()
    assert "offset pitch: +1 gives -" in io.out and "REFUSED" in io.err


def test_a_csv_without_the_columns_is_an_error(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_us,roll\n0,0\n")
    assert cli.main(["identify", "--from-csv", str(bad)]) == 1
    assert "missing columns" in capsys.readouterr().err


@pytest.mark.parametrize("target", ["indi", "l1"])
def test_from_csv_sets_the_effectiveness_of_indi_and_l1(tmp_path, target):
    """indi's and l1's g_hat are in G's own unit: --target writes them from G."""
    out = tmp_path / "start.toml"
    argv = ["identify", "--target", target, "--from-csv", str(_csv(tmp_path / "r.csv")), "--out", str(out)]
    assert cli.main(argv) == 0
    cfg = config_mod.load_config(str(out))
    assert cfg.controller.name == target
    assert cfg.params_for(target)["g_hat"] == pytest.approx(254.6, rel=0.02)
