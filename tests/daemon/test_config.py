"""dnacd.config: schema, generated files in sync, one test per class of mistake."""

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from dnacd.config import SCHEMA, ConfigError, load_config, read_signing_key, render_markdown, render_toml

REPO = Path(__file__).resolve().parents[2]


def test_config_toml_and_docs_are_generated_from_the_schema():
    assert (REPO / "config.toml").read_text() == render_toml(), \
        "config.toml out of date: python -m dnacd.config --toml > config.toml"
    assert (REPO / "docs" / "config.md").read_text() == render_markdown(), \
        "docs/config.md out of date: python -m dnacd.config --markdown > docs/config.md"


def test_embedded_default_equals_config_toml():
    a = load_config(None)
    b = load_config(REPO / "config.toml")
    assert a.to_dict() == b.to_dict()
    assert a.link.endpoint == "udpout:127.0.0.1:14560"
    for k in SCHEMA:
        assert k.doc and (k.choices or k.type in (bool, str) or k.lo is not None), k.dotted


def test_overrides_dotted_and_nested():
    c = load_config(None, {"link.endpoint": "udpin:127.0.0.1:0", "controller": {"name": "none"},
                           "log.level": None})
    assert c.link.endpoint == "udpin:127.0.0.1:0" and c.controller.name == "none" and c.log.level == "info"


@pytest.mark.parametrize("table, words", [
    ({"link": {"endpiont": "x"}}, ["link.endpiont", "allowed keys", "endpoint"]),
    ({"linc": {}}, ["[linc]", "allowed"]),
    ({"watchdog": {"hold_s": "1"}}, ["watchdog.hold_s", "'1'", "not a number", "[0, 600]"]),
    ({"link": {"target_system": 1.5}}, ["link.target_system", "1.5", "not an integer"]),
    ({"link": {"signing_required": 1}}, ["link.signing_required", "boolean"]),
    ({"watchdog": {"ramp_s": 1e9}}, ["watchdog.ramp_s", "out of range", "[0, 600]"]),
    ({"controller": {"authority": 0.0}}, ["controller.authority", "out of range", "(0, 1]"]),
    ({"controller": {"name": "pid"}}, ["controller.name", "'pid'", "'dnac'"]),
    ({"link": {"endpoint": "tcp:1.2.3.4:5"}}, ["link.endpoint", "tcp", "udpin:HOST:PORT"]),
    ({"link": {"endpoint": "serial:/dev/ttyX:12345"}}, ["baud 12345"]),
    ({"control": {"socket_mode": "660"}}, ["control.socket_mode", "octal"]),
    ({"controller": {"nosuch": {"a": 1}}}, ["[controller.nosuch]"]),
    ({"link": {"signing_key_file": "/nonexistent/key"}}, ["signing_key_file", "/nonexistent/key", "cannot read"]),
    ({"link": {"signing_required": True}}, ["signing_required", "signing_key_file"]),
])
def test_bad_config_names_key_value_and_allowed(tmp_path, table, words):
    from tests.daemon.dproc import write_config
    p = write_config(tmp_path / "c.toml", table)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_signing_key_file_formats(tmp_path):
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "short").write_bytes(b"x" * 31)
    assert read_signing_key(str(tmp_path / "raw")) == raw
    assert read_signing_key(str(tmp_path / "hex")) == raw
    with pytest.raises(ConfigError) as e:
        read_signing_key(str(tmp_path / "short"))
    assert "31 bytes" in str(e.value) and "xxxx" not in str(e.value)
    c = load_config(None, {"link.signing_key_file": str(tmp_path / "raw")})
    assert c.signing_key == raw and raw.hex() not in repr(c) and "signing_key" not in str(c.to_dict()["link"]).replace("signing_key_file", "")


def test_not_toml(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[link\nendpoint=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


@pytest.mark.parametrize("table, words", [
    ({"link": {"bogus": 1}}, ["link.bogus"]),                                     # unknown key
    ({"watchdog": {"hold_s": "soon"}}, ["watchdog.hold_s", "not a number"]),      # wrong type
    ({"streams": {"attitude_hz": 1e6}}, ["streams.attitude_hz", "out of range"]),  # out of range
    ({"link": {"signing_key_file": "/nonexistent/k"}}, ["signing_key_file"]),     # missing key file
    ({"controller": {"name": "none", "none": {"gain": 1}}}, ["controller.none", "gain"]),  # controller table
])
def test_daemon_refuses_bad_config_and_sends_nothing(tmp_path, table, words):
    """The real daemon: clear message, non-zero exit, not one byte on the link."""
    from tests.daemon.dproc import write_config
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(0.5)
    port = vehicle.getsockname()[1]
    cfg = {"link": {"endpoint": f"udpout:127.0.0.1:{port}"}, "control": {"socket_path": str(tmp_path / "s.sock")}}
    for s, t in table.items():
        cfg.setdefault(s, {}).update(t)
    p = write_config(tmp_path / "bad.toml", cfg)
    r = subprocess.run([sys.executable, "-m", "dnacd", "run", "--config", str(p)], capture_output=True,
                       text=True, timeout=60, cwd=str(REPO))
    assert r.returncode != 0
    for w in words:
        assert w in r.stderr, (w, r.stderr)
    assert "Traceback" not in r.stderr
    with pytest.raises(socket.timeout):
        vehicle.recv(65536)
    vehicle.close()


def test_config_controller_choices_are_the_controllers_names():
    from dnacd.config import _CONTROLLER_CHOICES
    from dnacd.control import CONTROLLER_NAMES

    assert tuple(_CONTROLLER_CHOICES) == tuple(CONTROLLER_NAMES)


def test_a_retired_key_is_ignored_with_a_warning_naming_it(tmp_path, caplog):
    """watchdog.check_hz (the old polling rate) must not stop an upgraded vehicle's daemon."""
    p = tmp_path / "old.toml"
    p.write_text('[watchdog]\ncheck_hz = 500.0\nhold_s = 0.5\n')
    with caplog.at_level("WARNING", logger="dnacd.config"):
        cfg = load_config(p)
    assert cfg.watchdog.hold_s == 0.5
    assert "watchdog.check_hz is no longer used" in caplog.text
    p.write_text('[watchdog]\ncheck_hzz = 500.0\n')
    with pytest.raises(ConfigError, match="unknown key watchdog.check_hzz"):
        load_config(p)
