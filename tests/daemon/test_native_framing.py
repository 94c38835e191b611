"""The run-time choice of the hot path's framing (dnacd/link/native.py) and what each link reports.

The equivalence of the two framings with pymavlink is test_fastcodec_equivalence.py's;
here: CI builds the C scanner, the choice falls back to the pure loop (and says why) when
the module is missing, forced off or fails its self-test, a keyed link frames in Python
whatever was chosen, and a pymavlink failure on a frame that is not hot is handled alike
on both framings."""

from __future__ import annotations

import logging
import os
import types

import pytest
from pymavlink.dialects.v20 import common

from dnacd.link import native
from dnacd.link.codec import Codec, FrameSink

try:
    NATIVE, WHY_NOT = native.load(), None
except ImportError as exc:
    NATIVE, WHY_NOT = None, f"dnacd.link._frame_native not built ({exc})"
needs_native = pytest.mark.skipif(NATIVE is None, reason=WHY_NOT or "built")


@pytest.fixture
def fresh_choice(monkeypatch):
    """The choice made anew in the test (and the process's own restored after it)."""
    monkeypatch.setattr(native, "_choice", None)
    monkeypatch.delenv(native.ENV_PURE, raising=False)
    monkeypatch.delenv(native.ENV_PURE_FRAMING, raising=False)


def codec(**kw):
    return Codec(source_system=1, source_component=191, target_system=1, target_component=1, datagram=True, **kw)


def frame(msg) -> bytes:
    sink = FrameSink()
    common.MAVLink(sink, srcSystem=1, srcComponent=1).send(msg)
    return sink.buf


def test_ci_builds_the_native_framing():
    if os.environ.get("CI") != "true":
        pytest.skip("only CI must have it built (.ci/setup)")
    assert NATIVE is not None, WHY_NOT
    assert native.status()["path"] == "native", native.status()


@needs_native
def test_the_built_module_passes_its_self_test():
    assert native.self_test(NATIVE) is None


@pytest.mark.parametrize("var", [native.ENV_PURE, native.ENV_PURE_FRAMING])
def test_forced_pure(fresh_choice, monkeypatch, var):
    monkeypatch.setenv(var, "1")
    assert native.module() is None
    assert native.status() == {"path": "pure", "reason": f"pure path forced ({var}=1)"}
    c = codec()
    assert c._parser.path == "pure" and c.framing["path"] == "pure"
    assert "forced" in c.framing["reason"]


def test_a_missing_module_falls_back_with_a_warning(fresh_choice, monkeypatch, caplog):
    def missing():
        raise ImportError("no module named dnacd.link._frame_native")
    monkeypatch.setattr(native, "load", missing)
    with caplog.at_level(logging.WARNING, logger="dnacd.link.native"):
        assert native.module() is None
    assert "not available" in native.status()["reason"]
    assert any("hot-path framing: pure" in r.getMessage() for r in caplog.records)


@needs_native
def test_a_module_that_differs_fails_its_self_test(fresh_choice, monkeypatch):
    """A scanner that differs in one byte of one encoded frame is not taken."""
    def frame_off_by_one(payload, *args):
        b = NATIVE.frame(payload, *args)
        return b[:-1] + bytes([b[-1] ^ 1])
    broken = types.SimpleNamespace(Scanner=NATIVE.Scanner, frame=frame_off_by_one)
    assert native.self_test(broken).startswith("common: encode of ")
    monkeypatch.setattr(native, "load", lambda: broken)
    assert native.module() is None
    assert native.status()["reason"].startswith("native self-test failed: common: encode of ")

    class Deaf:  # frames like the real scanner but drops every message it accepts
        def __init__(self, *args):
            self.real = NATIVE.Scanner(*args)

        def scan(self, buf, i, out, seqs):
            return self.real.scan(buf, i, [], [])
    assert native.self_test(types.SimpleNamespace(Scanner=Deaf, frame=NATIVE.frame)).startswith("common: decode of ")


@needs_native
def test_a_keyed_link_frames_in_python_and_says_so():
    plain = codec(native=True)
    keyed = codec(native=True, signing_key=bytes(32), signing_link_id=1)
    assert plain.framing["path"] == "native"
    assert keyed.framing == {"path": "pure", "reason": "a signing key: signed links frame in Python (fastcodec.py)"}
    calls = []
    keyed._parser._parse_native = lambda data: calls.append(data)  # must not be reached
    f = frame(common.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    assert [m.roll for m in keyed.decode(f)] == [pytest.approx(0.1)] and calls == []
    assert codec(fast=False).framing["path"] == "pymavlink"


@pytest.mark.parametrize("flag", [False, pytest.param(True, marks=needs_native)], ids=["pure", "native"])
def test_a_pymavlink_failure_on_another_message_costs_the_buffer(flag):
    """pymavlink raising something other than MAVError on a frame that is not hot: the whole
    buffer is one bad frame on both framings, and the link goes on with the next one."""
    c = codec(native=flag)
    att = frame(common.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    ack = frame(common.MAVLink_command_ack_message(400, 0))

    def broken(_frame):
        raise RuntimeError("a pymavlink bug")
    c.mav.decode = broken
    assert c.decode(att + ack + att) == []
    assert c.stats.bad_frames == 1 and c.stats.as_dict()["messages"] == {}
    assert [m.get_type() for m in c.decode(att)] == ["ATTITUDE"]


@needs_native
def test_the_scanner_refuses_bad_specs_and_survives_misuse():
    """A spec it cannot frame is refused by name at construction; a Scanner never
    initialised frames nothing itself (every frame goes back to the caller), and
    bad arguments raise TypeError, never crash."""
    make = lambda *a: a  # noqa: E731
    S = NATIVE.Scanner
    with pytest.raises(ValueError, match="code c"):
        S([(30, 39, 4, "<4c", make)], 1, 1, False)  # char fields are not hot
    with pytest.raises(ValueError, match="is 10 bytes, the spec says 28"):
        S([(30, 39, 28, "<Ifh", make)], 1, 1, False)
    with pytest.raises(ValueError, match="msgid 30"):
        S([(30, 39, 4, "<I", "not callable")], 1, 1, False)
    att = frame(common.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    bare = S.__new__(S)
    assert bare.scan(att, 0, [], []) == (0, 0, 0, 0, 0, len(att))  # not hot here: handed back whole
    with pytest.raises(TypeError):
        bare.scan(att, 0, (), [])
