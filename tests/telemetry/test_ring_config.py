"""The bounded ring (order, drop counting, lapping) and [telemetry] validation."""

from __future__ import annotations

import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dnacd.core.params import ConfigError, parse_table
from dnacd.telemetry import Telemetry, TelemetryConfig
from dnacd.telemetry.ring import Ring
from dnacd.telemetry.telemetry import OffTelemetry


@settings(max_examples=200, deadline=None)
@given(size=st.integers(1, 50), ops=st.lists(st.one_of(st.integers(1, 120), st.none()), max_size=40))
def test_ring_drains_in_order_and_counts_every_overwritten_row(size, ops):
    r = Ring(size)
    pushed = 0
    got = []
    for op in ops:
        if op is None:
            got += r.drain()
        else:
            for _ in range(op):
                r.push((pushed,))
                pushed += 1
    got += r.drain()
    seq = [g[0] for g in got]
    assert seq == sorted(seq) and len(set(seq)) == len(seq)
    assert len(seq) + r.dropped == pushed
    # What survives is always the newest rows.
    if pushed:
        assert seq[-1] == pushed - 1
    assert r.pending() == 0


def test_ring_max_rows_leaves_the_rest_for_the_next_drain():
    r = Ring(10)
    for i in range(8):
        r.push((i,))
    assert [x[0] for x in r.drain(max_rows=3)] == [0, 1, 2]
    assert r.pending() == 5
    assert [x[0] for x in r.drain()] == [3, 4, 5, 6, 7]


def test_ring_concurrent_producer_never_yields_torn_or_reordered_rows():
    r = Ring(64)
    n = 200_000
    got = []
    done = threading.Event()

    def produce():
        for i in range(n):
            r.push((i, -i))
        done.set()

    th = threading.Thread(target=produce)
    th.start()
    while not done.is_set():
        got += r.drain()
    th.join()
    got += r.drain()
    assert all(a == -b for a, b in got)
    seq = [a for a, _ in got]
    assert seq == sorted(seq)
    assert len(seq) + r.dropped == n
    assert r.dropped > 0  # a 64-row ring against a tight loop must have lapped


def test_defaults_match_the_agreed_interface():
    c = parse_table(TelemetryConfig, {})
    assert (c.mode, c.url, c.bind, c.grpc_port, c.web_port, c.path, c.rate_hz, c.buffer_steps) == (
        "off", "rerun+http://127.0.0.1:9876/proxy", "127.0.0.1", 9876, 9090, "dnacd.rrd", 10.0, 20000)


@pytest.mark.parametrize("section, key", [
    ({"mode": "stream"}, "telemetry.mode='stream'"),
    ({"url": "http://x:9876/proxy"}, "telemetry.url="),
    ({"url": "rerun+http://x:9876/"}, "telemetry.url="),
    ({"bind": "localhost"}, "telemetry.bind='localhost'"),
    ({"grpc_port": 70000}, "telemetry.grpc_port=70000"),
    ({"web_port": "9090"}, "telemetry.web_port='9090'"),
    ({"rate_hz": 0}, "telemetry.rate_hz=0"),
    ({"rate_hz": True}, "telemetry.rate_hz=True"),
    ({"buffer_steps": 2}, "telemetry.buffer_steps=2"),
    ({"path": ""}, "telemetry.path=''"),
    ({"colour": 1}, "telemetry.colour"),
    ({"mode": "serve", "grpc_port": 9000, "web_port": 9000}, "telemetry.web_port=9000"),
])
def test_bad_values_raise_naming_key_and_value(section, key):
    with pytest.raises(ConfigError) as ei:
        Telemetry.from_config(section)
    assert key in str(ei.value)


def test_off_is_a_no_op_object():
    tel = Telemetry.from_config({"mode": "off"})
    assert isinstance(tel, OffTelemetry)
    tel.step(0, (0, 0), (0, 0), (0, 0), (0, 0), None, None, 1.0)
    tel.event(0, "info", "x")
    tel.training(0, 1, 0.5)
    tel.link_rates(0, {"ATTITUDE": 250.0})
    tel.pose(0, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0))
    s = tel.stats()
    assert s["mode"] == "off" and s["sent_rows"] == 0 and s["errors"] == 0
    tel.close()
