"""The station configuration file (TOML) of ``socc serve`` (and what ``socc ioc`` writes).

The keys of the PV contract (``docs/pv-interface.md``)::

    [station]
    cavities = ["C1", "C2", "C3", "C4"]   # names, in order ({C} in the PV names)
    hard_max = 30.0                       # MV/m: no set point is ever written above it
    stale_s = 1.0                         # no complete pulse for this long: state `holding`

    [limits]                              # tested quench limit per cavity, MV/m
    C1 = 25.3

and socc's own, every one with a default (``docs/service.md`` lists them all):

* ``[station]`` ``name``; ``type`` (``auto``, ``per-cavity``, ``vector-sum``: which set point
  the station publishes, found out from its PVs by default); ``rise_limit`` (MV/m per pulse,
  0.1); ``hard_max`` may also be a table of per-cavity values.
* ``[channels]``: the facility's names (:mod:`.channels`), e.g. amplitude/phase waveforms.
* ``[detector]``: ``method``, ``evaluator``, ``threshold``, ``reference_pulses``,
  ``memory_pulses``, ``accept_sigmas``, ``guard_pulses`` (:class:`socc.detect.Detector`).
* ``[socc]``: any keyword of :class:`socc.control.SOCCController` (``approach``, ``min_step``, ...).
* ``[service]``: ``assembly_timeout_s`` (0.05: a waveform later than this after the first of
  its pulse makes its cavity ``missing``), ``access_group`` (the ACF group of the writable PVs,
  ``DEFAULT``), ``heartbeat_s`` (0.5).
* ``[archive]``: ``rotate_mb`` (1024) and ``rotate_minutes`` (60) of ``--archive``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from .channels import ChannelMap

__all__ = ["ServiceConfig", "ConfigError", "load_config", "dump_config"]

STATION_TYPES = ("auto", "per-cavity", "vector-sum")
DETECTOR_KEYS = ("method", "evaluator", "threshold", "reference_pulses", "memory_pulses", "accept_sigmas",
                 "guard_pulses")
SOCC_KEYS = ("approach", "max_step", "min_step", "retry_factor", "quenches_to_recover", "recovery_drop",
             "recovery_pulses", "max_rise", "watchdog_pulses", "watchdog_drop", "floor", "uncertainty",
             "min_back_off", "clean_pulses", "release_pulses", "audit_size")


class ConfigError(ValueError):
    """A station configuration that cannot be used (the message names the key)."""


def _number(where, value, *, minimum=None, strict=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if integer and int(value) != value:
        raise ConfigError(f"{where} must be a whole number, got {value!r}")
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        raise ConfigError(f"{where} must be {'>' if strict else '>='} {minimum}, got {value!r}")
    return int(value) if integer else float(value)


@dataclass(frozen=True)
class ServiceConfig:
    """Everything ``socc serve`` needs to know about a station (see the module notes)."""

    cavities: tuple[str, ...]
    hard_max: dict = field(default_factory=dict)          # cavity -> MV/m (absent: 1.1 x its limit)
    station_hard_max: float | None = None                 # vector-sum set point ceiling, MV/m
    stale_s: float = 1.0
    limits: dict = field(default_factory=dict)            # cavity -> MV/m
    name: str | None = None
    station_type: str = "auto"
    rise_limit: float = 0.1
    channels: ChannelMap = field(default_factory=ChannelMap)
    detector: dict = field(default_factory=dict)
    socc: dict = field(default_factory=dict)
    assembly_timeout_s: float = 0.05
    access_group: str = "DEFAULT"
    heartbeat_s: float = 0.5
    rotate_mb: float = 1024.0
    rotate_minutes: float = 60.0

    def __post_init__(self):
        names = tuple(self.cavities)
        if not names or len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(f"station.cavities must be a list of unique, non-empty names, got {list(names)}")
        object.__setattr__(self, "cavities", names)
        for table in ("limits", "hard_max"):
            values = getattr(self, table)
            unknown = sorted(set(values) - set(names))
            if unknown:
                raise ConfigError(f"[{table}] names cavities {unknown} that are not in station.cavities {list(names)}")
            for cavity, value in values.items():
                _number(f"{table}.{cavity}", value, minimum=0, strict=True)
        if self.station_hard_max is not None:
            _number("station.hard_max", self.station_hard_max, minimum=0, strict=True)
        _number("station.stale_s", self.stale_s, minimum=0, strict=True)
        _number("station.rise_limit", self.rise_limit, minimum=0, strict=True)
        _number("service.assembly_timeout_s", self.assembly_timeout_s, minimum=0, strict=True)
        _number("service.heartbeat_s", self.heartbeat_s, minimum=0, strict=True)
        _number("archive.rotate_mb", self.rotate_mb, minimum=0, strict=True)
        _number("archive.rotate_minutes", self.rotate_minutes, minimum=0, strict=True)
        if self.station_type not in STATION_TYPES:
            raise ConfigError(f"station.type must be one of {STATION_TYPES}, got {self.station_type!r}")
        for key in self.detector:
            if key not in DETECTOR_KEYS:
                raise ConfigError(f"[detector] has no key {key!r}; known: {list(DETECTOR_KEYS)}")
        for key in self.socc:
            if key not in SOCC_KEYS:
                raise ConfigError(f"[socc] has no key {key!r}; known: {list(SOCC_KEYS)}")

    @classmethod
    def default(cls, n_cavities: int, **changes) -> "ServiceConfig":
        """A configuration with cavities ``C1 .. Cn`` and every default."""
        return cls(cavities=tuple(f"C{i + 1}" for i in range(int(n_cavities))), **changes)

    def hard_max_of(self, cavity: str) -> float | None:
        """The ceiling of ``cavity``'s set point, MV/m: configured, or 1.1 x its limit, or None."""
        if cavity in self.hard_max:
            return float(self.hard_max[cavity])
        if cavity in self.limits:
            return 1.1 * float(self.limits[cavity])
        return None

    def with_(self, **changes) -> "ServiceConfig":
        return replace(self, **changes)


def _table(data, key, where):
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where}[{key}] must be a table, got {type(value).__name__}")
    return value


def load_config(path, *, cavities=None) -> ServiceConfig:
    """Read a station configuration file; ``cavities`` (a count) stands in for a missing
    ``station.cavities``. Unknown tables or keys are refused by name (a typo must not pass
    silently)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    known = {"station", "limits", "channels", "detector", "socc", "service", "archive"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {unknown}; known: {sorted(known)}")
    station = _table(data, "station", "")
    station_known = {"cavities", "hard_max", "stale_s", "name", "type", "rise_limit"}
    if sorted(set(station) - station_known):
        raise ConfigError(f"{path}: [station] has no key(s) {sorted(set(station) - station_known)}; "
                          f"known: {sorted(station_known)}")
    names = station.get("cavities")
    if names is None:
        if cavities is None:
            raise ConfigError(f"{path}: station.cavities is missing (or give --cavities N)")
        names = [f"C{i + 1}" for i in range(int(cavities))]
    if not isinstance(names, list):
        raise ConfigError(f"{path}: station.cavities must be a list of names, got {names!r}")
    hard_max = station.get("hard_max")
    per_cavity, station_max = {}, None
    if isinstance(hard_max, dict):
        per_cavity = hard_max
    elif hard_max is not None:
        value = _number("station.hard_max", hard_max, minimum=0, strict=True)
        per_cavity = {name: value for name in names}
        station_max = value
    service, archive = _table(data, "service", ""), _table(data, "archive", "")
    for table, keys in (("service", {"assembly_timeout_s", "access_group", "heartbeat_s"}),
                        ("archive", {"rotate_mb", "rotate_minutes"})):
        extra = sorted(set(_table(data, table, "")) - keys)
        if extra:
            raise ConfigError(f"{path}: [{table}] has no key(s) {extra}; known: {sorted(keys)}")
    options = {name: value for name, value in (
        ("stale_s", station.get("stale_s")), ("name", station.get("name")), ("station_type", station.get("type")),
        ("rise_limit", station.get("rise_limit")), ("assembly_timeout_s", service.get("assembly_timeout_s")),
        ("access_group", service.get("access_group")), ("heartbeat_s", service.get("heartbeat_s")),
        ("rotate_mb", archive.get("rotate_mb")), ("rotate_minutes", archive.get("rotate_minutes")),
    ) if value is not None}
    try:
        return ServiceConfig(cavities=tuple(names), hard_max=dict(per_cavity), station_hard_max=station_max,
                             limits=dict(_table(data, "limits", "")),
                             channels=ChannelMap.from_table(_table(data, "channels", "")),
                             detector=dict(_table(data, "detector", "")), socc=dict(_table(data, "socc", "")),
                             **options)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def dump_config(config: ServiceConfig) -> str:
    """The TOML text of ``config``'s station, limits and hard maxima (what ``socc ioc
    --write-config`` writes for ``socc serve``)."""
    quote = lambda s: '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'
    key = lambda s: s if s.replace("_", "").replace("-", "").isalnum() else quote(s)
    lines = ["[station]"]
    if config.name:
        lines.append(f"name = {quote(config.name)}")
    lines.append("cavities = [" + ", ".join(quote(c) for c in config.cavities) + "]")
    lines.append(f"stale_s = {config.stale_s!r}")
    lines.append(f"rise_limit = {config.rise_limit!r}")
    lines.append(f"type = {quote(config.station_type)}")
    if config.hard_max:
        lines += ["", "[station.hard_max]"] + [f"{key(c)} = {float(v)!r}" for c, v in config.hard_max.items()]
    if config.limits:
        lines += ["", "[limits]"] + [f"{key(c)} = {float(v)!r}" for c, v in config.limits.items()]
    return "\n".join(lines) + "\n"

