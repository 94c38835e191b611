"""dnacd.link: endpoint strings, the codec's filtering (foreign ids, CRC, signing), stats."""

import pytest
from pymavlink.dialects.v20 import common as mav

from dnacd.link.codec import Codec
from dnacd.link.endpoint import EndpointError, parse_endpoint
from dnacd.link.stats import LinkStats

KEY = bytes(range(32))


class Sink:
    def __init__(self):
        self.buf = b""

    def write(self, b):
        self.buf = bytes(b)


def frame(msg, sysid=1, comp=1, key=None, link_id=0):
    m = mav.MAVLink(Sink(), srcSystem=sysid, srcComponent=comp)
    if key:
        from dnacd.link.signing import setup_signing
        setup_signing(m, key, link_id, True)
    m.send(msg)
    return m.file.buf


def att(t=1000):
    return mav.MAVLink_attitude_message(t, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)


def test_endpoints():
    assert str(parse_endpoint("udpin:127.0.0.1:0")) == "udpin:127.0.0.1:0"
    e = parse_endpoint("serial:/dev/ttyACM0:921600")
    assert (e.kind, e.device, e.baud) == ("serial", "/dev/ttyACM0", 921600)
    for bad in ["udp:1.2.3.4:5", "udpout:1.2.3.4:0", "udpin:localhost:5", "serial:ttyS0:57600",
                "udpin:127.0.0.1:70000", "udpout:127.0.0.1:x", "nothing"]:
        with pytest.raises(EndpointError):
            parse_endpoint(bad)


def codec(**kw):
    return Codec(source_system=1, source_component=191, target_system=1, target_component=1, **kw)


def test_foreign_frames_ignored_and_counted():
    c = codec()
    data = frame(att(), sysid=2) + frame(att(), comp=2) + frame(att(), sysid=1, comp=1)
    out = c.decode(data)
    assert len(out) == 1 and c.stats.foreign_frames == 2


def test_crc_errors_and_garbage_counted_never_raise():
    c = codec()
    f = bytearray(frame(att()))
    f[12] ^= 0xFF
    assert c.decode(bytes(f)) == []
    assert c.stats.crc_errors == 1
    assert c.decode(b"\x00garbage\x13" * 10) == []
    assert c.stats.bad_frames >= 1
    assert len(c.decode(frame(att(2000)))) == 1  # resyncs


def test_signing_required_rejects_unsigned_and_forged():
    c = codec(signing_key=KEY, signing_required=True)
    assert c.decode(frame(att(1000))) == []                          # unsigned
    assert c.decode(frame(att(1004), key=bytes(32))) == []           # wrong key
    assert c.stats.signing_rejected == 2
    good = c.decode(frame(att(1008), key=KEY))
    assert len(good) == 1 and good[0].get_signed()


def test_signing_optional_accepts_unsigned_but_not_forged():
    c = codec(signing_key=KEY, signing_required=False)
    assert len(c.decode(frame(att(1000)))) == 1
    assert c.decode(frame(att(1004), key=bytes(32))) == []
    assert c.stats.signing_rejected == 1


def test_outgoing_frames_signed_with_link_id():
    c = codec(signing_key=KEY, signing_link_id=7)
    b = c.encode(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    rx = mav.MAVLink(None)
    from dnacd.link.signing import setup_signing
    setup_signing(rx, KEY, 0, True)
    m = rx.parse_char(b)
    assert m.get_signed() and m.get_link_id() == 7


def test_drops_from_fcu_time_gaps():
    s = LinkStats()
    m = s.msg("ATTITUDE")
    for t in [0, 4, 8, 20, 24]:
        m.timed(t, 4.0)
    assert m.drops == 2
    s.seq(10)
    s.seq(13)
    assert s.seq_gaps == 2


def test_udp_datagrams_are_self_contained_serial_reads_are_a_stream():
    udp = codec(datagram=True)
    assert udp.decode(b"\xfd\xff") == []  # a MAVLink 2 start promising 255 bytes, then nothing
    assert len(udp.decode(frame(att(1000)))) == 1  # the next datagram is not swallowed
    assert udp.stats.bad_frames == 1
    ser = codec(datagram=False)
    f = frame(att(1004))
    assert ser.decode(f[:7]) == [] and len(ser.decode(f[7:])) == 1  # a frame across two reads
