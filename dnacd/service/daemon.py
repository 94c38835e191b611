"""The dnacd daemon shell: transports, timers, control socket, sd_notify, telemetry.

Everything that decides lives in :class:`dnacd.core.core.DaemonCore` (pure,
no I/O); this module moves bytes and time to it and its commands to the
link. One asyncio event loop, no threads on the hot path. Every ATTITUDE is
answered inside the transport's receive callback (no queue hop): bytes ->
messages.decode -> core.on_sample -> messages.encode -> transport.send. The
control task wakes exactly when the core says something is due
(core.next_wake: the watchdog's next staleness deadline, the repeated zeros
after a cut, the heartbeat, stream requests, health), once a second for the
link's housekeeping, and at least every IDLE_WAKE_S; when the loop stops,
heartbeats stop.

Around the flight path the shell keeps what outlives a run, in the state
directory (dnacd.service.paths.state_dir): the MAVLink signing timestamp
(statefiles.SigningStamp, so it never goes back across a restart), the
learned weights between flights (dnacd.service.learned, applied at start and
at each disarm), and the flight record (dnacd.service.blackbox: one append per
offset on the step path, everything else on a writer thread). State files are
written by a background thread while running (statefiles.BackgroundWriter),
never on the loop; memory is locked at start as [runtime] mlock says
(dnacd.service.memlock).

Public API: :class:`Daemon` with run(), status(), operator_cut(),
operator_resume(), request_stop(), and ``core`` once prepare() ran.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time

from dnacd.config import Config, ConfigError
from dnacd.control import kernels
from dnacd.core.core import DaemonCore
from dnacd.extras import check_config as check_extras
from dnacd.link.codec import Codec
from dnacd.link.endpoint import parse_endpoint
from dnacd.link import dialects
from dnacd.link.autodetect import AutoMessages
from dnacd.link.messages import CommonMessages
from dnacd.link.rosflight import RosflightMessages
from dnacd.link.stats import LinkStats
from dnacd.link.signing import signing_timestamp
from dnacd.service import gcpolicy, learned, memlock
from dnacd.service.blackbox import Recorder
from dnacd.service.memlock import MemLock, MemLockError
from dnacd.service.paths import state_dir
from dnacd.service.pipeline import Pipeline
from dnacd.service.statefiles import BackgroundWriter, SigningStamp, write_atomic

log = logging.getLogger("dnacd.daemon")

_HOUSEKEEPING_S = 1.0  # link rates, transport check, telemetry's link rates


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if f == f else None


def _wake_up(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


def build_controller(cfg: Config):
    """The configured controller (blocking: a trainer worker may take seconds
    to import torch). Raises ConfigError for a bad [controller.<name>] table."""
    from dnacd.training.build import build_controller as build
    c = cfg.controller
    try:
        return build(c.name, cfg.params_for(c.name), authority=c.authority,
                     max_dt_s=c.max_dt_s, seed=c.seed, lockstep=c.lockstep)
    except ValueError as e:
        raise ConfigError(f"[controller.{c.name}]: {e}") from None


def build_messages(cfg: Config, stats: LinkStats, *, datagram: bool, periods_ms: dict, on_decided=None,
                   signing_timestamp: int | None = None):
    """The link's codec and translator from the [link] section (its dialect;
    "auto": decided at the first HEARTBEAT, then on_decided(name, translator)).
    signing_timestamp: the first signing timestamp [10 us since 2015-01-01]
    (default the clock's). Raises ConfigError when the dialect is unavailable
    or cannot do what is asked."""
    c = cfg.link

    def translator(name: str):
        try:
            dialect = dialects.load(name)
            codec = Codec(source_system=c.source_system, source_component=c.source_component,
                          target_system=c.target_system, target_component=c.target_component,
                          stats=stats, signing_key=cfg.signing_key, signing_link_id=c.signing_link_id,
                          signing_required=c.signing_required, datagram=datagram, dialect=dialect,
                          signing_timestamp=signing_timestamp)
        except (dialects.DialectError, ValueError) as e:
            raise ConfigError(f"[link] dialect = {c.dialect!r}: {e}") from None
        cls = RosflightMessages if name == "rosflight" else CommonMessages
        return cls(codec, periods_ms=periods_ms, target_system=c.target_system,
                   target_component=c.target_component, group_mlx=c.group_mlx)

    if c.dialect != "auto":
        return translator(c.dialect)
    try:
        rosflight = dialects.load("rosflight")
    except dialects.DialectError as e:
        log.warning("dialect auto: only common can be detected (%s)", e)
        rosflight = None
    return AutoMessages(translator, target_system=c.target_system, target_component=c.target_component,
                        rosflight_dialect=rosflight, common_dialect=dialects.load("common"), on_decided=on_decided)


class Daemon:
    """The companion-computer daemon for one autopilot.

    config: a validated :class:`dnacd.config.Config`; notifier: a
    dnacd.service.sdnotify.Notifier (or None). The controller and the core are
    built in prepare() (run() calls it) so a bad ``[controller.<name>]`` table
    is reported there (exit 1), before anything is sent.
    """

    def __init__(self, config: Config, *, notifier=None) -> None:
        self.cfg = config
        self.notifier = notifier
        self.endpoint = parse_endpoint(config.link.endpoint)
        self.stats = LinkStats()
        self.core: DaemonCore | None = None
        self.messages: CommonMessages | None = None
        self.pipeline: Pipeline | None = None
        self.transport = None
        self.telemetry = None
        self.server = None
        self.phase = "starting"
        self.bound = ""
        self.reconnects = 0
        self._started_mono = time.monotonic()
        self._stop = False
        self._sleeper: asyncio.Future | None = None  # the control task's pending sleep
        self._exit_code = 0
        self.gc: gcpolicy.GcWatch | None = None
        self.state_dir: str | None = None
        self.stamp: SigningStamp | None = None  # the persisted signing timestamp (signing on)
        self.writer: BackgroundWriter | None = None  # state files written off the event loop
        self.memlock: MemLock | None = None
        self.blackbox: Recorder | None = None
        self.weights = {"rule": config.controller.weights_between_flights, "restored": False, "why": "",
                        "flights": 0, "saves": 0, "resets": 0}
        self._initial_learned: dict | None = None  # rule "reset": the weights each flight starts from
        self._was_armed = False
        self._next_status = 0.0
        self._next_weights = 0.0

    # -- public API ----------------------------------------------------------------
    async def run(self) -> int:
        """Run until request_stop(); returns the exit code (0 after a graceful stop)."""
        try:
            self.prepare()
        except ConfigError as e:
            log.error("invalid configuration: %s", e)
            self.close_controller()
            return 1
        try:
            self.memlock = memlock.apply(self.cfg.runtime.mlock)
        except MemLockError as e:
            log.error("%s", e)
            self.close_controller()
            return 1
        log.info("%s", self.memlock.why)
        try:
            await self._open_link()
        except OSError as e:
            log.error("cannot open link %s: %s", self.cfg.link.endpoint, e)
            self.close_controller()
            return 1
        try:
            await self._start_server()
        except Exception as e:  # AlreadyRunning, ControlSocketError, OSError
            log.error("control socket: %s", e)
            self.transport.close()
            self.close_controller()
            return 1
        self._start_telemetry()
        kernels.choice()  # made (self-test, one log line) at start-up even where no controller asked
        # Start-up is done: what it built is frozen out of every later collection (gcpolicy.py).
        self.gc = gcpolicy.settle()
        self.phase = "running"
        log.info("dnacd running: controller %s, link %s (bound %s), signing %s",
                 self.core.controller.name, self.cfg.link.endpoint, self.bound,
                 "required" if self.cfg.link.signing_required else ("on" if self.messages.codec.signing else "off"))
        if self.notifier is not None:
            self.notifier.ready(f"controller {self.core.controller.name} on {self.bound}")
        try:
            await self._control_task()
        finally:
            await self._shutdown()
        return self._exit_code

    def status(self) -> dict:
        """The status document (JSON-serializable; see the team interfaces)."""
        now = time.monotonic()
        core = self.core
        link = {"endpoint": self.cfg.link.endpoint, "bound": self.bound,
                "connected": self._connected(now),
                "signing": bool(self.messages and self.messages.codec.signing),
                "signing_required": bool(self.cfg.link.signing_required),
                "dialect": (self.messages.name if self.messages is not None else None) or self.cfg.link.dialect,
                "streams_accepted": sorted(self.messages.stream_message(m)
                                           for m in (core.requests.accepted if core else ()))}
        link.update(self.stats.as_dict())
        link["reconnects"] = self.reconnects
        if self.messages is not None:  # how the hot messages are framed: native (C) or pure Python, and why
            link["framing"] = self.messages.codec.framing
        fcu = self.messages.fcu_offsets if self.messages is not None else None
        if fcu is not None:  # the firmware's own offset counters (rosflight)
            link["fcu_offsets"] = dict(fcu)
        doc = {"state": self.phase, "uptime_s": round(now - self._started_mono, 3)}
        if core is not None:
            doc.update(core.status(now))
        else:
            doc["controller"] = self.cfg.controller.name
        doc["link"] = link
        doc["kernels"] = kernels.status()  # which step kernels run: native (C) or pure Python, and why
        if self.gc is not None:
            doc["loop"] = dict(doc.get("loop") or {}, gc=self.gc.status())
        if self.memlock is not None:
            doc["memory"] = self.memlock.status()
        if core is not None:
            doc["weights"] = dict(self.weights, w_norm=_num(core.controller.snapshot().get("w_norm")))
        if self.blackbox is not None:
            doc["blackbox"] = self.blackbox.stats()
        if self.telemetry is not None:
            try:
                doc["telemetry"] = self.telemetry.stats()
            except Exception as e:
                doc["telemetry"] = {"error": str(e)}
        return doc

    def operator_cut(self, reason: str = "operator") -> None:
        """Cut the augmentation until operator_resume() (reason is logged)."""
        self._send(self.core.operator_cut(reason, time.monotonic()))

    def operator_resume(self) -> None:
        """Allow re-engagement (after the hold time and the ramp)."""
        self.core.operator_resume()

    def request_stop(self) -> None:
        """Graceful stop: zero offsets go out, the link closes, run() returns 0."""
        if not self._stop:
            log.info("stop requested")
        self._stop = True
        self._kick()

    def prepare(self) -> None:
        """Build the controller and the core now (blocking: a trainer worker may
        take seconds to import torch); run() calls it if nobody did. Raises
        ConfigError for a bad [controller.<name>] table. Nothing is sent before run()."""
        if self.core is None:
            # A key whose value needs an extra that is not installed (telemetry
            # without rerun, the torch backend without torch) stops here, before
            # the state directory or the link is touched: nothing is sent, the
            # message names key and extra.
            check_extras(self.cfg)
            self._open_state()
            ts = self._start_signing_stamp()
            # The link's translator first: a dialect that is not there fails before a trainer starts.
            self.messages = build_messages(self.cfg, self.stats, datagram=self.endpoint.kind != "serial",
                                           periods_ms=DaemonCore.stream_periods_ms(self.cfg),
                                           on_decided=self._on_dialect, signing_timestamp=ts)
            self.core = DaemonCore(self.cfg, build_controller(self.cfg),
                                   request_streams=not self.messages.fixed_streams)
            self._apply_weights_rule()
            self._open_blackbox()

    # -- learned weights between flights (dnacd/service/learned.py) ----------------------
    def _apply_weights_rule(self) -> None:
        """At start: continue from the saved weights or not, as the rule says."""
        ctrl = self.core.controller
        rule = self.cfg.controller.weights_between_flights
        self._initial_learned = ctrl.learned_state() if rule == "reset" else None
        saved = learned.load(self.state_dir) if rule != "reset" else None
        ok, why = learned.decide(rule, saved, ctrl.name, learned.fingerprint(self.cfg))
        if ok:
            try:
                ctrl.restore_learned(saved["state"])
            except ValueError as e:
                ok, why = False, f"saved weights do not fit ({e}): initial weights"
        self.weights.update(restored=ok, why=why)
        log.info("learned weights: %s", why)

    def _save_weights(self, *, background: bool) -> None:
        """keep / reset_on_change: the learned state to the state directory."""
        ctrl = self.core.controller
        if self.cfg.controller.weights_between_flights == "reset" or not self.weights["flights"]:
            return  # (never armed in this run: nothing was learned, the saved file stays as it is)
        state = ctrl.learned_state()
        if not state:
            return
        data = learned.encode(ctrl.name, learned.fingerprint(self.cfg), state, self.weights["flights"])
        path = os.path.join(self.state_dir, learned.WEIGHTS_FILE)
        self.weights["saves"] += 1
        if background:
            self.writer.submit(path, data)
            return
        try:
            write_atomic(path, data)
        except (OSError, ValueError) as e:
            log.error("cannot save the learned weights to %s: %s", path, e)

    def _flight_edge(self, now: float) -> None:
        """Arm and disarm (the autopilot's HEARTBEAT): a flight begins or ends."""
        armed = self.core.armed
        if armed == self._was_armed:
            return
        self._was_armed = armed
        t = self.core.vstate.t_us
        if armed:
            self.weights["flights"] += 1
            log.info("armed: flight %d begins", self.weights["flights"])
        else:
            log.info("disarmed: flight %d ends", self.weights["flights"])
            self._record_weights("disarm")
            self._save_weights(background=True)
            if self._initial_learned:  # reset: the next flight starts from the initial weights
                try:
                    self.core.controller.restore_learned(self._initial_learned)
                    self.weights["resets"] += 1
                except ValueError as e:
                    log.error("cannot reset the learned weights: %s", e)
        if self.blackbox is not None:
            self.blackbox.record("flight", {"armed": armed, "t_fcu_us": t, "flight": self.weights["flights"]})

    # -- the flight record (dnacd/service/blackbox.py) ----------------------------------
    def _open_blackbox(self) -> None:
        bb = self.cfg.blackbox
        if not bb.enabled or self.blackbox is not None:
            return
        directory = os.path.abspath(os.path.expanduser(bb.dir)) if bb.dir else os.path.join(self.state_dir,
                                                                                             "blackbox")
        try:
            self.blackbox = Recorder(directory, int(bb.max_total_mb * 1e6), bb.files, offsets=bb.offsets)
            if not os.access(directory, os.W_OK | os.X_OK):
                self.blackbox.close()
                self.blackbox = None
                raise PermissionError(f"{directory} is not writable")
        except OSError as e:
            raise ConfigError(f"blackbox.dir = {bb.dir!r}: cannot create {directory} ({e}); allowed: a "
                              "writable directory, or enabled = false") from None
        from dnacd import __version__
        self.blackbox.record("start", {"version": __version__, "pid": os.getpid(),
                                       "controller": self.core.controller.name, "weights": self.weights["why"],
                                       "config": self.cfg.to_dict()})

    def _record_weights(self, why: str) -> None:
        if self.blackbox is None:
            return
        ctrl = self.core.controller
        try:
            state = ctrl.learned_state()
            w_norm = ctrl.snapshot().get("w_norm")
        except Exception as e:  # a broken controller must not stop the record
            state, w_norm = {}, None
            why = f"{why} (learned_state failed: {e})"
        self.blackbox.record("weights", {"why": why, "t_fcu_us": self.core.vstate.t_us, "w_norm": w_norm,
                                         "state": state})

    def _on_cut(self) -> None:
        """A cut's first zero left (the pipeline's hook): into the record."""
        if self.blackbox is not None and self.core.cut_log:
            self.blackbox.record("cut", dict(self.core.cut_log[-1], active=sorted(self.core.wd.active)))

    def _blackbox_tick(self, now: float) -> None:
        bb = self.blackbox
        if bb is None:
            return
        if now >= self._next_status:
            self._next_status = now + self.cfg.blackbox.status_period_s
            bb.record("status", self.status())
        if now >= self._next_weights:
            self._next_weights = now + self.cfg.blackbox.weights_period_s
            self._record_weights("periodic")

    def _close_blackbox(self) -> None:
        bb = self.blackbox
        if bb is None:
            return
        self._record_weights("stop")
        core = self.core
        bb.record("stop", {"steps": core.steps, "offsets_sent": core.offsets_sent,
                           "zero_offsets_sent": core.zero_offsets_sent, "cuts": dict(core.wd.cuts),
                           "dropped": bb.dropped})
        bb.close()

    def close_controller(self) -> None:
        """Close the controller (its trainer worker); for a daemon that never ran."""
        if self.core is not None:
            try:
                self.core.controller.close()
            except Exception:
                log.exception("controller close failed")
        if self.writer is not None:
            self.writer.close()
        if self.blackbox is not None and self.phase == "starting":  # never ran: nothing else to record
            self.blackbox.close()

    # -- the state directory -----------------------------------------------------------
    def _open_state(self) -> None:
        if self.state_dir is not None:
            return
        configured = self.cfg.runtime.state_dir
        try:
            self.state_dir = state_dir(configured)
        except OSError as e:
            raise ConfigError(f"runtime.state_dir = {configured!r}: cannot create the state directory "
                              f"({e}); allowed: a writable directory, or empty for the default") from None
        self.writer = BackgroundWriter()

    def _start_signing_stamp(self) -> int | None:
        """The first signing timestamp (never behind the saved one), saved at once; None without signing."""
        if self.cfg.signing_key is None or self.cfg.link.dialect == "rosflight":
            return None
        self.stamp = SigningStamp(self.state_dir, self.cfg.runtime.signing_timestamp_save_s)
        ts = self.stamp.start(signing_timestamp())
        try:  # before anything is signed: a crash from here on restarts past it
            write_atomic(self.stamp.path, self.stamp.encode(ts, clean=False))
        except OSError as e:
            raise ConfigError(f"runtime.state_dir = {self.state_dir!r}: cannot save the signing timestamp "
                              f"({e}); allowed: a writable directory") from None
        self.stamp.mark_saved(time.monotonic(), ts)
        return ts

    def _signing_ticks(self) -> int | None:
        codec = self.messages.codec if self.messages is not None else None
        return codec.mav.signing.timestamp if codec is not None and codec.signing else None

    def _save_stamp(self, now: float, final: bool = False) -> None:
        ticks = self._signing_ticks()
        if self.stamp is None or ticks is None:
            return
        if final:  # at stop, on this thread: nothing is sent after it
            try:
                write_atomic(self.stamp.path, self.stamp.encode(ticks, clean=True))
            except OSError as e:
                log.error("cannot save the signing timestamp to %s: %s", self.stamp.path, e)
            return
        if self.stamp.due(now, ticks):
            self.writer.submit(self.stamp.path, self.stamp.encode(ticks, clean=False))
            self.stamp.mark_saved(now, ticks)

    def _on_dialect(self, name: str, translator) -> None:
        """dialect = "auto" decided (at start, or anew after a link loss)."""
        self.core.new_link(translator.fixed_streams)

    def _redetect(self, why: str) -> None:
        """dialect = "auto": after a link loss the port may hold another autopilot; detect it anew."""
        m = self.messages
        if isinstance(m, AutoMessages) and m.name is not None:
            log.warning("%s: the autopilot's dialect will be detected anew (was %s)", why, m.name)
            m.reset()

    def _transport_send(self, data: bytes) -> None:
        self.transport.send(data)

    def _kick(self) -> None:
        """Wake the control task now (something it schedules changed)."""
        if self._sleeper is not None:
            _wake_up(self._sleeper)

    # -- start/stop ------------------------------------------------------------------
    async def _open_link(self) -> None:
        c = self.cfg.link
        # The transport is made below with the pipeline's on_data as its callback.
        self.pipeline = Pipeline(self.messages, self.core, self._transport_send, self._kick)
        if self.blackbox is not None:
            self.pipeline.on_cut = self._on_cut
            if self.blackbox.record_offsets:
                self.pipeline.record_offset = self.blackbox.offset
        if self.endpoint.kind == "serial":
            from dnacd.link.transport_serial import SerialTransport
            self.transport = SerialTransport(self.endpoint, self.pipeline.on_data, reconnect_min_s=c.reconnect_min_s,
                                             reconnect_max_s=c.reconnect_max_s, on_state=self._on_link_state)
            self.core.wd.link(False)
        else:
            from dnacd.link.transport_udp import UdpTransport
            self.transport = UdpTransport(self.endpoint, self.pipeline.on_data, peer_timeout_s=c.peer_timeout_s)
        self.bound = await self.transport.open()
        if self.endpoint.kind == "udpin":
            print(f"DNACD LINK {self.bound}", flush=True)
    async def _start_server(self) -> None:
        try:
            from dnacd.service.ctlsock import ControlServer
            from dnacd.service.paths import socket_path
        except ImportError:  # pragma: no cover - CLI package absent
            log.warning("no control socket (dnacd.service.ctlsock not installed)")
            return
        path = socket_path(self.cfg.control.socket_path)
        self.server = ControlServer(path, self.cfg.control.socket_mode, self)
        await self.server.start()

    def _start_telemetry(self) -> None:
        sec = self.cfg.telemetry
        if sec.mode == "off":
            return
        try:
            from dnacd.telemetry import Telemetry
            self.telemetry = Telemetry.from_config(sec)
            self.core.attach_observer(self.telemetry)
        except Exception as e:  # telemetry is never worth stopping the control loop for
            log.warning("telemetry disabled: %s", e)
            self.telemetry = None

    async def _shutdown(self) -> None:
        self.phase = "stopping"
        # From here on nothing but zeros leaves (core.stop): the receive callback may
        # still run while the control socket closes, and must not send a fresh
        # offset after the final zeros (the vehicle would hold it until its timeout).
        final = self.core.stop(time.monotonic())
        if self.notifier is not None:
            try:
                self.notifier.stopping()
            except Exception:
                pass
        # Graceful: the autopilot sees explicit zeros, not just a timeout.
        if self.transport is not None:
            self._send(final)
        if self.server is not None:
            try:
                await self.server.close()
            except Exception:
                log.exception("control socket close failed")
        if self.transport is not None:
            self.transport.close()
        if self.writer is not None:
            self.writer.close()  # its pending writes first: the final ones below must be the last
        self._save_stamp(time.monotonic(), final=True)
        self._save_weights(background=False)
        self._close_blackbox()
        self.close_controller()
        gcpolicy.release(self.gc)
        self.gc = None
        if self.telemetry is not None:
            try:
                self.telemetry.close()
            except Exception:
                log.exception("telemetry close failed")
        core = self.core
        log.info("dnacd stopped: %d steps, %d offsets, %d zero offsets, cuts %s",
                 core.steps, core.offsets_sent, core.zero_offsets_sent, core.wd.cuts)

    # -- the control task --------------------------------------------------------------
    async def _control_task(self) -> None:
        loop = asyncio.get_running_loop()
        core = self.core
        next_slow = 0.0
        while not self._stop:
            now = time.monotonic()
            self.pipeline.tick(now)
            self._flight_edge(now)
            self._blackbox_tick(now)
            if now >= next_slow:
                next_slow = now + _HOUSEKEEPING_S
                self._housekeeping(now)
            if self.notifier is not None:
                self.notifier.watchdog()
            if self._stop:
                break
            core.wake_early = False  # next_wake() below sees what tick() scheduled
            await self._sleep_until(loop, min(core.next_wake(now), next_slow))

    def _housekeeping(self, now: float) -> None:
        self.stats.refresh_rates(now)
        self.transport.check()
        self._save_stamp(now)
        if self.blackbox is not None:
            self.blackbox.flush()
        core = self.core
        # Heartbeat lost: the cut's zeros went out in the old dialect first, then detect anew.
        if core.hb_mono is not None and not core.heartbeat_fresh(now) and not core.zeros_pending:
            self._redetect("autopilot heartbeat lost")
        if self.telemetry is not None and self.core.observing:
            try:
                self.telemetry.link_rates(self.core.vstate.t_us or 0,
                                          {n: s.rate_hz for n, s in self.stats.messages.items()})
            except Exception:
                pass

    async def _sleep_until(self, loop, when: float) -> None:
        """Sleep until ``when`` [monotonic s, the loop's clock] or a _kick()."""
        fut = loop.create_future()
        self._sleeper = fut
        h = loop.call_at(when, _wake_up, fut)
        try:
            await fut
        finally:
            h.cancel()
            self._sleeper = None

    # -- receive and send ---------------------------------------------------------------
    def _on_link_state(self, up: bool) -> None:
        if up and (self.stats.reconnects or self.core.hb_mono is not None):
            self.reconnects += 1
            self.stats.reconnects = self.reconnects
        self._send(self.core.link_state(up, time.monotonic()))
        if not up:  # nothing can be sent on a lost serial link: detect anew at once
            self._redetect("serial link lost")

    def _send(self, cmds) -> None:
        self.pipeline.send_commands(cmds)

    def _connected(self, now: float) -> bool:
        return bool(self.transport is not None and self.transport.up and self.core is not None
                    and self.core.heartbeat_fresh(now))
