"""socc's own PVs (docs/pv-interface.md, "What socc serve publishes"), on p4p SharedPVs.

This module only wires values to PVs: normative types (NTScalar, NTEnum) with ``timeStamp``
(the decided pulse's time and its number in ``userTag``), ``alarm`` severities and
``display.units``. Read-only PVs have no put handler, so p4p refuses every put to them.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .engine import MODES, STATES, STATUSES

__all__ = ["ServicePVs", "stamp", "NO_ALARM", "MINOR", "MAJOR", "INVALID"]

NO_ALARM, MINOR, MAJOR, INVALID = 0, 1, 2, 3
#: alarm severity of each cavity status
STATUS_SEVERITY = {"ok": NO_ALARM, "reference": NO_ALARM, "no-rf": NO_ALARM, "invalid": MINOR, "missing": INVALID}


def stamp(seconds: float, user_tag: int = 0) -> dict:
    """A ``timeStamp`` structure: seconds past the epoch, nanoseconds and the pulse number."""
    whole = math.floor(seconds)
    return {"secondsPastEpoch": int(whole), "nanoseconds": int(round((seconds - whole) * 1e9)) % 1_000_000_000,
            "userTag": int(user_tag) & 0x7FFFFFFF}


class ServicePVs:
    """The PVs of one station's service; ``pvs`` maps every name to its SharedPV."""

    def __init__(self, prefix, cavities, *, vector_sum=False, mode="monitor", put_mode=None, put_relearn=None):
        from p4p.nt import NTEnum, NTScalar
        from p4p.server.thread import SharedPV

        self.prefix = prefix
        self.cavities = tuple(cavities)
        self._values = {}
        self._nt = {"d": NTScalar("d", display=True), "i": NTScalar("i", display=True),
                    "l": NTScalar("l", display=True), "enum": NTEnum()}
        now = stamp(time.time())

        def scalar(code, value, units=""):
            nt = self._nt[code]
            return SharedPV(nt=nt, initial={"value": value, "display.units": units, "timeStamp": now,
                                            "alarm.severity": INVALID if code == "d" and not np.isfinite(value) else 0})

        def enum(choices, index=0):
            return SharedPV(nt=self._nt["enum"], initial={"value": {"index": index, "choices": list(choices)},
                                                           "timeStamp": now})

        self.pvs = {}
        self.cavity_pvs = []
        for name in self.cavities:
            base = f"{prefix}{name}:SOCC:"
            entry = {
                "ALARM": scalar("i", 0),
                "STATUS": enum(STATUSES, STATUSES.index("missing")),
                "SCORE": scalar("d", float("nan")),
                "HALF_BW": scalar("d", float("nan"), "Hz"),
                "SETPOINT": scalar("d", float("nan"), "MV/m"),
            }
            self.cavity_pvs.append(entry)
            self.pvs.update({base + key: pv for key, pv in entry.items()})
        station = f"{prefix}SOCC:"
        self.station = {
            "MODE": enum(MODES, MODES.index(mode)),
            "PULSE_ID": scalar("l", 0),
            "MISSED": scalar("l", 0),
            "LATENCY": scalar("d", float("nan"), "ms"),
            "HEARTBEAT": scalar("l", 0),
            "STATE": enum(STATES, STATES.index("starting")),
            "RELEARN": scalar("i", 0),
        }
        if vector_sum:
            self.station["SETPOINT"] = scalar("d", float("nan"), "MV/m")
        self.pvs.update({station + key: pv for key, pv in self.station.items()})
        if put_mode is not None:
            self.station["MODE"].put(put_mode)
        if put_relearn is not None:
            self.station["RELEARN"].put(put_relearn)

    # -- posting ---------------------------------------------------------------------------
    def _value(self, pv):
        """The Value this PV is posted with, built once (p4p copies a Value when it is posted,
        so one per PV can be refilled: three times cheaper than wrapping a dict every time)."""
        value = self._values.get(id(pv))
        if value is None:
            value = self._values[id(pv)] = pv.current().raw if hasattr(pv.current(), "raw") else pv.current()
        return value

    def _post(self, pv, code, value, when, severity=NO_ALARM, field="value"):
        """Post ``value`` into ``field`` (``"value.index"`` for an NTEnum) with the pulse's stamp."""
        V = self._value(pv)
        V[field] = value
        V["timeStamp.secondsPastEpoch"] = when["secondsPastEpoch"]
        V["timeStamp.nanoseconds"] = when["nanoseconds"]
        V["timeStamp.userTag"] = when["userTag"]
        V["alarm.severity"] = severity
        pv.post(V)

    def _post_enum(self, pv, index, when, severity=NO_ALARM):
        self._post(pv, "enum", index, when, severity, field="value.index")

    def post_pulse(self, result, missed: int, latency_ms: float | None = None, station_setpoint=None) -> None:
        """Post every cavity's decision and the station's counters for one decided pulse."""
        when = stamp(result.timestamp, result.pulse_id)
        for c, entry in enumerate(self.cavity_pvs):
            alarm = int(bool(result.alarm[c]))
            self._post(entry["ALARM"], "i", alarm, when, MAJOR if alarm else NO_ALARM)
            status = str(result.status[c])
            self._post_enum(entry["STATUS"], STATUSES.index(status), when, STATUS_SEVERITY[status])
            for key, value in (("SCORE", result.score[c]), ("HALF_BW", result.half_bandwidth_hz[c]),
                               ("SETPOINT", result.setpoint[c])):
                value = float(value)
                self._post(entry[key], "d", value, when, NO_ALARM if np.isfinite(value) else INVALID)
        if station_setpoint is not None and "SETPOINT" in self.station:
            value = float(station_setpoint)
            self._post(self.station["SETPOINT"], "d", value, when, NO_ALARM if np.isfinite(value) else INVALID)
        self._post(self.station["PULSE_ID"], "l", int(result.pulse_id), when)
        self._post(self.station["MISSED"], "l", int(missed), when)
        if latency_ms is not None:
            self._post(self.station["LATENCY"], "d", float(latency_ms), when)

    def post_missed(self, missed: int) -> None:
        self._post(self.station["MISSED"], "l", int(missed), stamp(time.time()))

    def post_latency(self, latency_ms: float, pulse_id: int, seconds: float) -> None:
        self._post(self.station["LATENCY"], "d", float(latency_ms), stamp(seconds, pulse_id))

    def post_heartbeat(self, count: int) -> None:
        self._post(self.station["HEARTBEAT"], "l", int(count), stamp(time.time()))

    def post_state(self, state: str) -> None:
        self._post_enum(self.station["STATE"], STATES.index(state), stamp(time.time()),
                        MINOR if state in ("holding", "starting") else NO_ALARM)

    def post_mode(self, mode: str) -> None:
        self._post_enum(self.station["MODE"], MODES.index(mode), stamp(time.time()))
