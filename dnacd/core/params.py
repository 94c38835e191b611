"""Parameters declared once: units, ranges, allowed values and docs as field metadata.

Contract: a parameter dataclass subclasses :class:`Params` (frozen) and
declares each key with :func:`param` (default, unit, doc, range or choices).
From that one declaration come

- validation: constructing the dataclass checks every field (type, range,
  choices, extra check) and then the class's own :meth:`Params.check`
  (relations between fields); :func:`parse_table` turns a TOML table into the
  dataclass. Both raise :class:`ConfigError` naming the key, the bad value and
  what is allowed;
- the text conversion of ``section.key=value`` overrides (:meth:`Key.parse_text`);
- the documentation (:func:`keys_of` gives each key's unit, doc and
  :meth:`Key.allowed` text, which dnacd.config renders into config.toml and
  docs/).

A field declared without :func:`param` is not a configuration key (it is set
by code, not by a config file). Pure: imports nothing of dnacd and does no I/O,
so dnacd/core and dnacd/control declare their parameters with it.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from typing import Any, Callable

_META = "dnacd.param"


class ConfigError(ValueError):
    """A bad configuration; the message names the key, the value and what is allowed."""


@dataclass(frozen=True)
class Spec:
    """What :func:`param` records on a field (see :func:`param`)."""

    unit: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | Callable[[], tuple] | None = None
    check: Callable[[Any], str | None] | None = None


def param(default: Any, *, unit: str, doc: str, range: tuple | None = None, lo_open: bool = False,
          choices: tuple | Callable[[], tuple] | None = None,
          check: Callable[[Any], str | None] | None = None) -> Any:
    """A dataclass field that is a configuration key.

    default: bool | int | float | str | tuple (of int or str); its type is the
    key's type. unit: the unit ("" only for strings, booleans and names; "1"
    for a dimensionless number). doc: one line. range: (lo, hi) inclusive, None
    for an open end; lo_open: the lower bound is exclusive. choices: allowed
    values (a tuple's items), or a function returning them (evaluated when
    used, so a registry can be imported lazily). check: value -> error text or
    None; its docstring describes what it accepts.
    """
    lo, hi = range if range is not None else (None, None)
    spec = Spec(unit=unit, doc=doc, lo=lo, hi=hi, lo_open=lo_open, choices=choices, check=check)
    return dataclasses.field(default=default, metadata={_META: spec})


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(v)


@dataclass(frozen=True, kw_only=True)
class Key(Spec):
    """One configuration key: a :func:`param` field of a section's dataclass.

    section: "link", "controller.dnac", ...; type: bool | int | float | str |
    tuple; item: a tuple's item type (else None); the rest is its :class:`Spec`.
    """

    section: str
    name: str
    type: type
    default: Any
    item: type | None = None

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}"

    def allowed_values(self) -> tuple | None:
        """The choices now (a registry function is called)."""
        return self.choices() if callable(self.choices) else self.choices

    def allowed(self) -> str:
        """Human text of what is allowed (used in errors and docs)."""
        choices = self.allowed_values()
        one = "one of " + ", ".join(repr(c) for c in choices) if choices is not None else ""
        if self.type is tuple:
            parts = [f"list of {self.item.__name__}" + (f", each {one}" if one else "")]
        elif one:
            return one
        else:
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

    def error(self, value: Any, why: str) -> ConfigError:
        return ConfigError(f"{self.dotted}={value!r} {why}; allowed: {self.allowed()}")

    def coerce(self, value: Any) -> Any:
        """The value checked and converted to the key's type (an int for a
        float key, an integral float for an int key, a list for a tuple key);
        raises ConfigError."""
        if self.type is tuple:
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
                raise self.error(value, f"is a {type(value).__name__}, not a list")
            out = tuple(self._scalar(v, self.item, value) for v in value)
        else:
            out = self._scalar(value, self.type, value)
            if self.lo is not None and (out < self.lo or (self.lo_open and out == self.lo)):
                raise self.error(value, "is out of range")
            if self.hi is not None and out > self.hi:
                raise self.error(value, "is out of range")
        if self.check is not None:
            err = self.check(out)
            if err:
                raise self.error(value, f"is invalid ({err})")
        return out

    def _scalar(self, v: Any, kind: type, whole: Any) -> Any:
        what = "an item" if self.type is tuple else ""
        if kind is bool:
            if not isinstance(v, bool):
                raise self.error(whole, f"{what or 'is'} not a boolean (true/false)".strip())
            return v
        if kind is int:
            # An integral float (100.0) is the integer it spells; 1.5 is not an integer.
            if isinstance(v, float) and math.isfinite(v) and v.is_integer():
                v = int(v)
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.error(whole, f"{what + ' ' if what else ''}is a {type(v).__name__}, not an integer")
        elif kind is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.error(whole, f"{what + ' ' if what else ''}is a {type(v).__name__}, not a number")
            v = float(v)
            if not math.isfinite(v):
                raise self.error(whole, f"{what + ' ' if what else ''}is not finite")
        elif kind is str:
            if not isinstance(v, str):
                raise self.error(whole, f"{what + ' ' if what else ''}is a {type(v).__name__}, not a string")
        choices = self.allowed_values()
        if choices is not None and v not in choices:
            raise ConfigError(f"{self.dotted}={whole!r} is not allowed; "
                              f"allowed: {self.allowed()}")
        return v

    def parse_text(self, text: str) -> Any:
        """An override's text as this key's value, checked: a TOML value
        (``30``, ``true``, ``[2, 3]``, ``"x"``), or for a string key the bare text."""
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text  # a bare word; coerce names it if the key is not a string
        if self.type is str and not isinstance(value, str):
            value = text  # log.level=1 is the text "1", which coerce then refuses by name
        return self.coerce(value)


_NO_VALUE = object()


def unknown_key(section: str, name: str, allowed, value: Any = _NO_VALUE) -> ConfigError:
    """The error for a key the section does not have, listing the keys it has."""
    shown = "" if value is _NO_VALUE else f"={value!r}"
    return ConfigError(f"unknown key {section}.{name}{shown}; allowed keys in [{section}]: "
                       f"{', '.join(allowed) or '(none: it takes no keys)'}")


def keys_of(cls: type, section: str | None = None) -> tuple[Key, ...]:
    """The configuration keys of a :class:`Params` dataclass, in declaration order."""
    section = cls.SECTION if section is None else section
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_META)
        if spec is None:
            continue
        d = f.default
        kind = type(d)
        item = type(d[0]) if kind is tuple and d else (str if kind is tuple else None)
        out.append(Key(section=section, name=f.name, type=kind, default=d, item=item,
                       **{s.name: getattr(spec, s.name) for s in dataclasses.fields(Spec)}))
    return tuple(out)


class Params:
    """Base of parameter dataclasses (declare them ``@dataclass(frozen=True)``).

    SECTION: the dotted config section named in errors ("watchdog",
    "controller.dnac"). FIXED: keys a variant forces whatever the table says
    (e.g. an ablation), applied by :func:`parse_table`. Instances are also a
    read-only mapping of their configuration keys (``dict(p)``, ``p["key"]``).
    """

    SECTION = ""
    FIXED: dict = {}

    def __post_init__(self) -> None:
        for k in keys_of(type(self)):
            v = getattr(self, k.name)
            c = k.coerce(v)
            if c is not v:
                object.__setattr__(self, k.name, c)  # frozen: store the converted value
        self.check()

    def check(self) -> None:
        """Relations between fields; raise ConfigError naming the keys. Override."""

    def fail(self, key: str, why: str) -> ConfigError:
        """A ConfigError naming ``SECTION.key=value`` and why (for :meth:`check`)."""
        return ConfigError(f"{self.SECTION}.{key}={getattr(self, key)!r} {why}")

    def keys(self) -> list[str]:
        """The configuration keys (fields declared with param())."""
        return [k.name for k in keys_of(type(self))]

    def __getitem__(self, name: str) -> Any:
        if name not in self.keys():
            raise KeyError(name)
        return getattr(self, name)

    def get(self, name: str, default: Any = None) -> Any:
        return getattr(self, name) if name in self.keys() else default

    def as_dict(self) -> dict:
        return {n: getattr(self, n) for n in self.keys()}


def parse_table(cls: type, table: Any, where: str = "") -> Any:
    """A TOML table (dict) as the dataclass ``cls``, or ConfigError.

    Unknown keys are errors naming the allowed ones. ``cls.FIXED`` overrides the table.
    where: prefix of error messages (the file). Also accepts an instance of cls.
    """
    if isinstance(table, cls):
        return table
    prefix = f"{where}: " if where else ""
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}[{cls.SECTION}]={table!r} is not a table")
    keys = {k.name: k for k in keys_of(cls)}
    kw = {}
    for name, value in table.items():
        key = keys.get(name)
        if key is None:
            raise ConfigError(f"{prefix}{unknown_key(cls.SECTION, name, keys, value)}")
        try:
            kw[name] = key.coerce(value)
        except ConfigError as e:
            raise ConfigError(f"{prefix}{e}") from None
    kw.update(cls.FIXED)
    try:
        return cls(**kw)
    except ConfigError as e:
        raise ConfigError(f"{prefix}{e}") from None
