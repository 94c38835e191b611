"""dnacd's configuration: one declarative schema, one loader.

Every key is declared once in :data:`SCHEMA` with its type, default, unit,
range or choices and a one-line doc. From the schema come:

- the embedded default (``config.toml`` at the repository root is generated
  from it: ``python -m dnacd.config --toml > config.toml``; a test keeps the
  two in sync, so :func:`load_config(None)` needs no file on disk);
- the reference ``docs/config.md`` (``python -m dnacd.config --markdown``);
- validation: :func:`load_config` raises :class:`ConfigError` naming the key,
  the bad value and what is allowed, for unknown sections/keys, wrong types,
  values out of range, bad endpoints and missing/bad signing key files.

``[controller.<name>]`` tables are not checked here: they are passed verbatim
to :func:`dnacd.control.make_controller`, which validates them (the daemon
turns its ValueError into a ConfigError at start).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import tomllib
from dataclasses import dataclass, field
from typing import Any, Callable

from dnacd.link.endpoint import EndpointError, parse_endpoint
from dnacd.tomlwrite import toml_value

log = logging.getLogger(__name__)

SERVICE_CONFIG_PATH = "/etc/dnacd/config.toml"


class ConfigError(ValueError):
    """A bad configuration; the message names the key, the value and what is allowed."""


@dataclass(frozen=True)
class Key:
    """One configuration key.

    type: bool | int | float | str; unit: "" if none; lo/hi: inclusive bounds
    (lo_open: lower bound exclusive); choices: allowed values (str keys);
    check: extra validator returning an error text or None.
    """

    section: str
    name: str
    type: type
    default: Any
    unit: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = None

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}"

    def allowed(self) -> str:
        """Human text of what is allowed (used in errors and docs)."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        parts = [self.type.__name__]
        if self.lo is not None and self.hi is not None:
            parts.append(f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}]")
        elif self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {_num(self.lo)}")
        elif self.hi is not None:
            parts.append(f"<= {_num(self.hi)}")
        if self.check is not None and self.check.__doc__:
            parts.append(self.check.__doc__.strip())
        return " ".join(parts)


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(v)


def _check_endpoint(v: str) -> str | None:
    """(udpin:HOST:PORT | udpout:HOST:PORT | serial:DEVICE:BAUD)"""
    try:
        parse_endpoint(v)
    except EndpointError as e:
        return str(e)
    return None


def _check_mode(v: str) -> str | None:
    """(octal file mode string, e.g. "0660")"""
    try:
        m = int(v, 8)
    except ValueError:
        return "not an octal number"
    if not 0 <= m <= 0o777 or not v.startswith("0"):
        return "must be an octal mode between 0000 and 0777 written with a leading 0"
    return None


# Must equal dnacd.control.CONTROLLER_NAMES (a test checks); spelled out here so
# the config module does not import the controllers (numpy) to print its docs.
_CONTROLLER_CHOICES = ("none", "mrac", "dmrac", "dnac", "dnac_feedback", "dnac_outer")


def controller_names() -> tuple:
    """The controller names dnacd.control knows now (the lead adds variants)."""
    try:
        from dnacd.control import CONTROLLER_NAMES
        return tuple(CONTROLLER_NAMES)
    except Exception:  # pragma: no cover - controllers package broken
        return _CONTROLLER_CHOICES


K = Key
SCHEMA: tuple[Key, ...] = (
    # -- link ---------------------------------------------------------------
    K("link", "endpoint", str, "udpout:127.0.0.1:14560", "",
      "How to reach the autopilot: udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD.",
      check=_check_endpoint),
    K("link", "dialect", str, "common", "",
      "MAVLink dialect of the autopilot: common (MAVLink 2: PX4-style, sim_link), rosflight (MAVLink 1, "
      "ROSflight with the offset contract; set target_component = 250) or auto (from its first HEARTBEAT).",
      choices=("common", "rosflight", "auto")),
    K("link", "target_system", int, 1, "", "MAVLink system id of the autopilot (the only one listened to).", 1, 255),
    K("link", "target_component", int, 1, "", "MAVLink component id of the autopilot (the only one listened to).", 1, 255),
    K("link", "source_system", int, 1, "", "dnacd's own MAVLink system id (normally the vehicle's).", 1, 255),
    K("link", "source_component", int, 191, "", "dnacd's own MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).", 1, 255),
    K("link", "group_mlx", int, 0, "", "SET_ACTUATOR_CONTROL_TARGET group_mlx of the offsets.", 0, 255),
    K("link", "signing_key_file", str, "", "",
      "File with the MAVLink 2 signing key (32 raw bytes or 64 hex chars); empty = no signing."),
    K("link", "signing_required", bool, False, "",
      "Reject (and count) unsigned or badly signed incoming frames; needs signing_key_file."),
    K("link", "signing_link_id", int, 0, "", "MAVLink 2 signing link id of dnacd's outgoing frames.", 0, 255),
    K("link", "reconnect_min_s", float, 0.2, "s", "First retry delay after a serial device is lost.", 0.01, 60.0),
    K("link", "reconnect_max_s", float, 5.0, "s", "Longest retry delay (the delay doubles up to this).", 0.01, 600.0),
    K("link", "peer_timeout_s", float, 5.0, "s", "udpin: a peer not heard for this long is no longer sent to.", 0.1, 3600.0),
    # -- streams -----------------------------------------------------------
    K("streams", "attitude_hz", float, 250.0, "Hz", "ATTITUDE rate requested (MAV_CMD_SET_MESSAGE_INTERVAL); 0 = do not request.", 0.0, 2000.0),
    K("streams", "attitude_target_hz", float, 250.0, "Hz", "ATTITUDE_TARGET rate requested; 0 = do not request.", 0.0, 2000.0),
    K("streams", "actuator_control_target_hz", float, 250.0, "Hz", "ACTUATOR_CONTROL_TARGET rate requested; 0 = do not request.", 0.0, 2000.0),
    K("streams", "local_position_ned_hz", float, 50.0, "Hz", "LOCAL_POSITION_NED rate requested (telemetry only); 0 = do not request.", 0.0, 2000.0),
    K("streams", "request_retry_s", float, 1.0, "s", "Resend an unacknowledged or refused stream-rate request after this long.", 0.05, 60.0),
    # -- controller ----------------------------------------------------------
    K("controller", "name", str, "dnac", "", "Controller that computes the added torque.", choices=_CONTROLLER_CHOICES),
    K("controller", "authority", float, 0.2, "normalized torque", "Largest added torque per axis dnacd ever sends.", 0.0, 1.0, lo_open=True),
    K("controller", "max_dt_s", float, 0.05, "s", "Largest FCU-time step over which the adaptation is integrated.", 0.0, 1.0, lo_open=True),
    K("controller", "seed", int, 0, "", "Seed of the random inner-layer weights.", 0, 2**31 - 1),
    K("controller", "lockstep", bool, False, "",
      "Deterministic training (the step at a weight-apply deadline waits for the trainer); for simulation only."),
    # -- trainer ------------------------------------------------------------
    K("trainer", "hang_timeout_s", float, 10.0, "s", "A training cycle busy longer than this counts as a hung trainer (watchdog cut).", 0.1, 3600.0),
    # -- watchdog ------------------------------------------------------------
    K("watchdog", "attitude_timeout_ms", float, 50.0, "ms", "Cut when no ATTITUDE has arrived for this long (monotonic clock).", 1.0, 10000.0),
    K("watchdog", "target_timeout_ms", float, 50.0, "ms", "Cut when the newest ATTITUDE_TARGET is this much older than the newest ATTITUDE (FCU clock).", 1.0, 10000.0),
    K("watchdog", "torque_timeout_ms", float, 50.0, "ms", "Cut when the newest ACTUATOR_CONTROL_TARGET is this much older than the newest ATTITUDE (FCU clock).", 1.0, 10000.0),
    K("watchdog", "heartbeat_timeout_s", float, 3.0, "s", "Cut when no autopilot HEARTBEAT has arrived for this long (monotonic clock).", 0.1, 60.0),
    K("watchdog", "saturation_s", float, 2.0, "s", "Cut when an offset sits at the authority limit longer than this (FCU clock).", 0.01, 600.0),
    K("watchdog", "tracking_error_deg", float, 25.0, "deg", "Tracking-error limit |x - x_d| per axis.", 0.1, 180.0),
    K("watchdog", "tracking_error_s", float, 1.0, "s", "Cut when the tracking error exceeds its limit longer than this (FCU clock).", 0.0, 600.0),
    K("watchdog", "step_budget_us", float, 2000.0, "us", "A control step (datagram in -> offset out) longer than this is an overrun.", 10.0, 1e6),
    K("watchdog", "overrun_window", int, 50, "steps", "Overruns are counted over the last this-many steps.", 1, 100000),
    K("watchdog", "overrun_limit", int, 10, "steps", "Cut when this many overruns fall within the window.", 1, 100000),
    K("watchdog", "reboot_threshold_ms", float, 500.0, "ms", "FCU time going backwards by more than this is an autopilot reboot (less: a reordered sample, dropped).", 1.0, 1e7),
    K("watchdog", "hold_s", float, 1.0, "s", "A cut cause must have cleared for this long (FCU clock) before re-engaging.", 0.0, 600.0),
    K("watchdog", "ramp_s", float, 2.0, "s", "Authority ramps 0 -> 1 over this long after re-engaging (FCU clock).", 0.0, 600.0),
    K("watchdog", "zero_offsets", int, 3, "frames", "Zero offsets sent after a cut, then nothing until re-engaged.", 1, 100),
    # -- telemetry (read by dnacd.telemetry) ---------------------------------
    K("telemetry", "mode", str, "off", "", "Live logging to rerun.", choices=("off", "spawn", "connect", "serve", "save")),
    K("telemetry", "url", str, "rerun+http://127.0.0.1:9876/proxy", "", "mode=connect: the rerun viewer's gRPC URL."),
    K("telemetry", "bind", str, "127.0.0.1", "", "mode=serve: address the gRPC and web servers bind."),
    K("telemetry", "grpc_port", int, 9876, "", "mode=serve: gRPC port (0: pick a free one).", 0, 65535),
    K("telemetry", "web_port", int, 9090, "", "mode=serve: web viewer port (0: pick a free one).", 0, 65535),
    K("telemetry", "path", str, "dnacd.rrd", "", "mode=save: recording file."),
    K("telemetry", "rate_hz", float, 10.0, "Hz", "Rate the sender flushes buffered samples to rerun (the viewer updates at this rate; each flush costs the telemetry worker a few ms of CPU, see docs/telemetry.md).", 0.1, 1000.0),
    K("telemetry", "buffer_steps", int, 20000, "samples", "Ring size per telemetry stream.", 10, 10_000_000),
    # -- control socket -------------------------------------------------------
    K("control", "socket_path", str, "", "",
      "Control socket; empty = $RUNTIME_DIRECTORY, /run/dnacd, $XDG_RUNTIME_DIR or /tmp/dnacd-<uid> (see dnacd.service.paths)."),
    K("control", "socket_mode", str, "0660", "", "Permissions of the control socket.", check=_check_mode),
    K("control", "allow_debug", bool, False, "",
      "Accept the debug_stall command (blocks the event loop on purpose, to test the systemd watchdog); never in flight."),
    # -- log ----------------------------------------------------------------
    K("log", "level", str, "info", "", "Log level on stderr/journal.", choices=("debug", "info", "warning", "error", "critical")),
)

SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(k.section for k in SCHEMA))
_BY_DOTTED = {k.dotted: k for k in SCHEMA}

# Overrides the CLI offers (flag name -> dotted key).
COMMON_OVERRIDES = {
    "endpoint": "link.endpoint",
    "controller": "controller.name",
    "telemetry": "telemetry.mode",
    "log_level": "log.level",
    "socket": "control.socket_path",
}


class Section(dict):
    """A section's keys; also readable as attributes (``cfg.link.endpoint``)."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class Config:
    """A validated configuration.

    sections: {section: Section(key -> value)} for every schema key;
    controller_params: {controller name: its [controller.<name>] table};
    signing_key: the 32-byte key read from link.signing_key_file, or None
    (kept out of repr so it is never logged); source: where it came from.
    """

    sections: dict[str, Section]
    controller_params: dict[str, dict] = field(default_factory=dict)
    signing_key: bytes | None = field(default=None, repr=False)
    source: str = "<defaults>"

    def __getattr__(self, name: str) -> Section:
        secs = self.__dict__.get("sections", {})
        if name in secs:
            return secs[name]
        raise AttributeError(name)

    def get(self, dotted: str) -> Any:
        sec, key = dotted.split(".", 1)
        return self.sections[sec][key]

    def params_for(self, name: str | None = None) -> dict:
        """The [controller.<name>] table for the selected (or given) controller."""
        return dict(self.controller_params.get(name or self.sections["controller"]["name"], {}))

    def to_dict(self) -> dict:
        """Plain dict (for status/debug); the signing key is never included."""
        d = {s: dict(v) for s, v in self.sections.items()}
        for n, p in self.controller_params.items():
            d["controller"][n] = dict(p)
        return d


def _coerce(key: Key, value: Any, where: str) -> Any:
    """Type-check one value (ints are accepted for floats); raise ConfigError."""
    def bad(why: str) -> ConfigError:
        return ConfigError(f"{where}: {key.dotted} = {value!r} {why}; allowed: {key.allowed()}")

    if key.type is bool:
        if not isinstance(value, bool):
            raise bad("is not a boolean (true/false)")
        return value
    if key.type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad(f"is a {type(value).__name__}, not an integer")
    elif key.type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad(f"is a {type(value).__name__}, not a number")
        value = float(value)
        if not math.isfinite(value):
            raise bad("is not finite")
    elif key.type is str:
        if not isinstance(value, str):
            raise bad(f"is a {type(value).__name__}, not a string")
    if key.choices is not None:
        choices = controller_names() if key.dotted == "controller.name" else key.choices
        if value not in choices:
            raise ConfigError(f"{where}: {key.dotted} = {value!r} is not allowed; "
                              f"allowed: one of {', '.join(repr(c) for c in choices)}")
    if key.lo is not None and (value < key.lo or (key.lo_open and value == key.lo)):
        raise bad("is out of range")
    if key.hi is not None and value > key.hi:
        raise bad("is out of range")
    if key.check is not None:
        err = key.check(value)
        if err:
            raise bad(f"is invalid ({err})")
    return value


def read_signing_key(path: str) -> bytes:
    """Read a MAVLink 2 signing key file: exactly 32 raw bytes, or 64 hex chars
    (surrounding whitespace allowed). Raises ConfigError naming the file (never
    the key's content)."""
    where = f"link.signing_key_file = {path!r}"
    try:
        with open(path, "rb") as f:
            data = f.read(4096)
    except OSError as e:
        raise ConfigError(f"{where}: cannot read the key file ({e.strerror or e}); "
                          "allowed: a readable file with 32 raw bytes or 64 hex characters") from None
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    raise ConfigError(f"{where}: the file holds {len(data)} bytes that are neither 32 raw bytes "
                      "nor 64 hex characters; allowed: 32 raw bytes or 64 hex characters")


# Keys that older releases accepted: ignored with a warning, never an error.
RETIRED = {
    "watchdog.check_hz": "the staleness check now runs at each watchdog deadline instead of at a fixed rate",
}


def _merge_table(raw: dict, values: dict[str, dict], ctrl: dict[str, dict], where: str) -> None:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: the configuration must be a table of sections")
    for sec, table in raw.items():
        if sec not in SECTIONS:
            raise ConfigError(f"{where}: unknown section [{sec}]; allowed: {', '.join(SECTIONS)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{sec}] = {table!r} is not a table")
        for name, value in table.items():
            if sec == "controller" and isinstance(value, dict):
                names = controller_names()
                if name not in names:
                    raise ConfigError(f"{where}: unknown table [controller.{name}]; "
                                      f"allowed: one of {', '.join(names)}")
                ctrl.setdefault(name, {}).update(value)
                continue
            key = _BY_DOTTED.get(f"{sec}.{name}")
            if key is None and f"{sec}.{name}" in RETIRED:
                # A config written for an older dnacd must still fly: say so, ignore it.
                log.warning("%s: %s.%s is no longer used (%s); remove it", where, sec, name,
                            RETIRED[f"{sec}.{name}"])
                continue
            if key is None:
                allowed = ", ".join(k.name for k in SCHEMA if k.section == sec)
                raise ConfigError(f"{where}: unknown key {sec}.{name} = {value!r}; "
                                  f"allowed keys in [{sec}]: {allowed}")
            values[sec][name] = _coerce(key, value, where)


def _overrides_table(overrides: dict) -> dict:
    """{"link.endpoint": v} or {"link": {"endpoint": v}} -> nested table; None values skipped."""
    out: dict[str, dict] = {}
    for k, v in (overrides or {}).items():
        if v is None:
            continue
        if isinstance(v, dict) and "." not in k:
            out.setdefault(k, {}).update(v)
            continue
        if "." not in k:
            raise ConfigError(f"override {k!r} = {v!r}: expected 'section.key'; "
                              f"allowed: {', '.join(_BY_DOTTED)}")
        sec, name = k.split(".", 1)
        out.setdefault(sec, {})[name] = v
    return out


def defaults() -> dict[str, Section]:
    """Every schema key at its default."""
    out: dict[str, Section] = {s: Section() for s in SECTIONS}
    for k in SCHEMA:
        out[k.section][k.name] = k.default
    return out


def load_config(path: str | os.PathLike | None = None, overrides: dict | None = None) -> Config:
    """Load and validate a configuration.

    path: a TOML file, or None for the embedded default (== config.toml at the
    repository root). overrides: dotted keys (``{"link.endpoint": "..."}``) or
    section tables, applied after the file (None values ignored). Reads the
    signing key file if one is named. Raises ConfigError on any mistake.
    """
    values = defaults()
    ctrl: dict[str, dict] = {}
    source = "<defaults>"
    if path is not None:
        source = os.fspath(path)
        try:
            with open(source, "rb") as f:
                raw = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError(f"config file {source!r} does not exist") from None
        except OSError as e:
            raise ConfigError(f"config file {source!r}: cannot read it ({e.strerror or e})") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {source!r} is not valid TOML: {e}") from None
        _merge_table(raw, values, ctrl, source)
    _merge_table(_overrides_table(overrides or {}), values, ctrl, "override")
    link = values["link"]
    if link["reconnect_min_s"] > link["reconnect_max_s"]:
        raise ConfigError(f"{source}: link.reconnect_min_s = {link['reconnect_min_s']!r} is above "
                          f"link.reconnect_max_s = {link['reconnect_max_s']!r}; allowed: min <= max")
    wd = values["watchdog"]
    if wd["overrun_limit"] > wd["overrun_window"]:
        raise ConfigError(f"{source}: watchdog.overrun_limit = {wd['overrun_limit']!r} exceeds "
                          f"watchdog.overrun_window = {wd['overrun_window']!r}; allowed: limit <= window")
    key = None
    if link["signing_key_file"]:
        key = read_signing_key(link["signing_key_file"])
    elif link["signing_required"]:
        raise ConfigError(f"{source}: link.signing_required = true needs link.signing_key_file; "
                          "allowed: set signing_key_file, or signing_required = false")
    return Config(sections=values, controller_params=ctrl, signing_key=key, source=source)


# -- generated files ----------------------------------------------------------

def render_toml() -> str:
    """config.toml: every key at its default, with its doc, unit and range as comments."""
    lines = ["# dnacd configuration: the embedded default (the vehicle is sim_link on UDP localhost).",
             "# Generated from dnacd/config.py: python -m dnacd.config --toml > config.toml",
             "# The service reads /etc/dnacd/config.toml; reference: docs/config.md.",
             "# Controller parameters go in [controller.<name>] tables, e.g. [controller.dnac].",
             ""]
    for sec in SECTIONS:
        lines.append(f"[{sec}]")
        for k in SCHEMA:
            if k.section != sec:
                continue
            unit = f" [{k.unit}]" if k.unit else ""
            lines.append(f"# {k.doc}{unit} Allowed: {k.allowed()}.")
            lines.append(f"{k.name} = {toml_value(k.default)}")
        lines.append("")
    return "\n".join(lines)


def render_markdown() -> str:
    """docs/config.md: the reference table of every key."""
    out = ["# dnacd configuration reference", "",
           "Generated from the schema in `dnacd/config.py` by `python -m dnacd.config --markdown > docs/config.md`",
           "(a test fails when this file is out of date). The embedded default is `config.toml` at the",
           "repository root (`python -m dnacd.config --toml`); the systemd service reads `/etc/dnacd/config.toml`.",
           "A bad or unknown key stops dnacd at start with a message naming the key, the value and what is allowed.",
           "Keys of older releases that are no longer used are ignored with a warning: "
           + "; ".join(f"`{k}` ({why})" for k, why in RETIRED.items()) + ".",
           "",
           "Command-line overrides (`dnacd run`): " + ", ".join(f"`--{f.replace('_', '-')}` -> `{d}`"
                                                           for f, d in COMMON_OVERRIDES.items()) + ".",
           "",
           "`[controller.<name>]` tables (for example `[controller.dnac]`) are passed to the controller",
           "(`dnacd.control.make_controller`), which names any bad key; see the controller documentation.",
           "",
           "Signing key file (`link.signing_key_file`): exactly 32 raw bytes, or 64 hexadecimal characters",
           "(whitespace around them ignored). Make it readable by the dnacd user only (chmod 0600). The key",
           "never appears in the configuration, the logs or the status document.",
           ""]
    for sec in SECTIONS:
        out += [f"## [{sec}]", "", "| key | type | default | unit | allowed | meaning |", "|---|---|---|---|---|---|"]
        for k in SCHEMA:
            if k.section == sec:
                allowed = k.allowed().replace("|", "\\|")
                out.append(f"| `{k.name}` | {k.type.__name__} | `{toml_value(k.default)}` | {k.unit} "
                           f"| {allowed} | {k.doc} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """``python -m dnacd.config --toml|--markdown|--check FILE``."""
    argv = sys.argv[1:] if argv is None else argv
    if argv == ["--toml"]:
        sys.stdout.write(render_toml())
        return 0
    if argv == ["--markdown"]:
        sys.stdout.write(render_markdown())
        return 0
    if len(argv) == 2 and argv[0] == "--check":
        try:
            load_config(argv[1])
        except ConfigError as e:
            print(f"dnacd: config error: {e}", file=sys.stderr)
            return 2
        print(f"{argv[1]}: ok")
        return 0
    print("usage: python -m dnacd.config --toml | --markdown | --check FILE", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
