"""``[link] dialect = "auto"``: the dialect from the autopilot's first HEARTBEAT.

:class:`AutoMessages` is a translator that decides once: a HEARTBEAT from
``[link] target_system`` in MAVLink 1 framing means ROSflight (the only MAVLink 1 autopilot with the offset
contract); one in MAVLink 2 framing means the common dialect. Until then no
sample reaches the core (the watchdog holds the augmentation off: there is no
heartbeat yet either) and commands go out in the common dialect (a ROSflight
FCU ignores MAVLink 2 frames). From the decision on, every call goes to the
chosen translator, built by ``build(name)``; ``on_decided(name, translator)``
lets the shell adapt (ROSflight's streams cannot be requested).
"""

from __future__ import annotations

import logging

log = logging.getLogger("dnacd.link")


class AutoMessages:
    def __init__(self, build, *, target_system: int, target_component: int, rosflight_dialect, common_dialect,
                 on_decided=None) -> None:
        self._build = build
        self.target_system = target_system
        self.target_component = target_component
        self._failed = False
        self.on_decided = on_decided
        self.inner = None
        self.name: str | None = None
        self._common = build("common")  # what is sent before the decision
        self._rosflight = rosflight_dialect is not None
        # A listening parser, only until the decision (robust: garbage is dropped).
        self._v2 = common_dialect.MAVLink(None)
        self._v2.robust_parsing = True

    @property
    def fixed_streams(self) -> bool:
        return self.inner is not None and self.inner.fixed_streams

    @property
    def fcu_offsets(self):
        return self.inner.fcu_offsets if self.inner is not None else None

    @property
    def stats(self):
        return (self.inner or self._common).stats

    @property
    def codec(self):
        return (self.inner or self._common).codec

    def stream_message(self, stream: str) -> str:
        return (self.inner or self._common).stream_message(stream)

    def decode(self, data: bytes) -> list:
        if self.inner is None:
            if self._failed:
                return []
            found = self._detect(data)
            if found is None:
                self._common.stats.bytes_in += len(data)
                return []
            name, component = found
            try:
                self.inner = self._common if name == "common" else self._build(name)
            except Exception as e:  # e.g. signing configured for a MAVLink 1 vehicle: never fly on it
                self._failed = True
                log.error("autopilot speaks %s but its link cannot be set up: %s", name, e)
                return []
            self.name = name
            log.info("autopilot dialect: %s (from its HEARTBEAT, component %d)", name, component)
            if component != self.target_component:
                log.error("the autopilot's HEARTBEAT comes from component %d but [link] target_component = %d: "
                          "nothing it sends is listened to; set target_component = %d", component,
                          self.target_component, component)
            if self.on_decided is not None:
                self.on_decided(name, self.inner)
        return self.inner.decode(data)

    def encode(self, cmd) -> bytes:
        return (self.inner or self._common).encode(cmd)

    def _detect(self, data: bytes) -> tuple[str, int] | None:
        for m in _parse(self._v2, data):
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.target_system:
                # pymavlink's parser reads both framings; the frame's first byte tells which.
                if m.get_msgbuf()[:1] == b"\xfd":
                    return "common", m.get_srcComponent()
                if self._rosflight:
                    return "rosflight", m.get_srcComponent()
                log.warning("a MAVLink 1 HEARTBEAT, but the rosflight dialect is not generated: "
                            "run `python -m dnacd.link.dialects --build`")
        return None


def _parse(parser, data: bytes) -> list:
    try:
        return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    except Exception:  # hostile bytes must not stop the detection
        return []
