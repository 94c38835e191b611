"""The extra-subcommand table in dnacd.service.cli: listed only if the module exists,
imported only when invoked, broken modules reported, not crashed on."""

from __future__ import annotations

import contextlib
import io

from dnacd.service import cli

from . import fake_extra


def test_extra_module_loaded_only_when_invoked(monkeypatch, capsys):
    monkeypatch.setattr(cli, "EXTRA_COMMANDS", {
        "fake": ("tests.cli.fake_extra", "a fake"),
        "absent": ("tests.cli.no_such_module", "never listed"),
        "broken": ("tests.cli.conftest", "exists but lacks the contract"),
    })
    assert set(cli.available_extras()) == {"fake", "broken"}
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert cli.main(["--help"]) == 0
    assert "fake" in out.getvalue() and "absent" not in out.getvalue()
    assert cli.main(["fake", "--n", "3"]) == 7 and fake_extra.CALLS[-1] == 3
    assert cli.main(["broken"]) == 1
    assert "must define add_arguments" in capsys.readouterr().err
    assert cli.main(["absent"]) == 2  # not a known subcommand: usage error
