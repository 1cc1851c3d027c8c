"""JSON schemas and records of the bridge's Foxglove channels (no ROS calls here).

Channels (one set per axis, e.g. x):
- `/x/loop`: one message per displayed sample (see `sampling.LoopJoiner`), fields in SI units
  plus µm copies of the positions for readable plots;
- `/x/loop_statistics`: the loop's health counters and samples/s, at most `statistics_rate_hz`;
- `<topic>` of every ParameterEstimates topic (e.g. `/x/estimates`): values as an array, by
  name (`estimates.<name>`) and their standard deviations (`std.<name>`);
- `/x/stage_events`: every stage event.
Message log times are simulated time t_k = k / fs in nanoseconds (the stamps of the frames).
"""
from __future__ import annotations

import math
from typing import Any

_NUMBER = {"type": "number"}


def _object(title: str, properties: dict[str, Any], required: tuple[str, ...] = ()) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties, "required": list(required)}


def _described(description: str, kind: str = "number") -> dict[str, Any]:
    return {"type": kind, "description": description}


LOOP_SCHEMA = _object("nanopos.LoopSample", {
    "t": _described("simulated time k / fs, s"),
    "k": _described("sample index", "integer"),
    "r": _described("reference position, m"),
    "rdot": _described("reference velocity, m/s"),
    "y": _described("measured displacement y_m (ADC), m"),
    "w": _described("true displacement w (simulation truth), m"),
    "error": _described("tracking error e = r - y_m, m"),
    "r_um": _described("reference, µm"),
    "y_um": _described("measured displacement, µm"),
    "w_um": _described("true displacement, µm"),
    "error_um": _described("tracking error, µm"),
    "u": _described("control input u (feed-forward + feedback) at the u_a scale, V"),
    "u_ff": _described("feed-forward part of u, V"),
    "applied_voltage": _described("u_a at the actuator after the amplifier, V"),
    "force_voltage": _described("force-sensor voltage v_f, V"),
    "charge": _described("actuator charge q, C"),
}, ("t", "k"))

_STATISTICS_FIELDS = ("samples", "frames", "overruns", "dac_saturations", "amplifier_saturations",
                      "adc_saturations", "rejected_samples", "watchdog_trips")
STATISTICS_SCHEMA = _object("nanopos.LoopStatistics", {
    "t": _described("time of the statistics (header stamp), s"),
    "mode": _described("composed | distributed | open_loop", "string"),
    **{name: _described(name.replace("_", " "), "integer") for name in _STATISTICS_FIELDS},
    "safe_state": _described("actuator held in its safe state", "boolean"),
    "samples_per_second": _described("wall-clock stepping rate over the last frame, samples/s"),
    "frame_compute_time_mean_s": _described("mean frame compute time, s"),
    "frame_compute_time_max_s": _described("longest frame compute time, s"),
}, ("t",))

ESTIMATES_SCHEMA = _object("nanopos.ParameterEstimates", {
    "t": _described("time the estimates hold for, s"),
    "sample": _described("sample index k", "integer"),
    "method": _described("estimator", "string"),
    "names": {"type": "array", "items": {"type": "string"}},
    "units": {"type": "array", "items": {"type": "string"}},
    "values": {"type": "array", "items": _NUMBER, "description": "estimates in the order of names (SI)"},
    "estimates": {"type": "object", "additionalProperties": _NUMBER, "description": "estimates by name (SI)"},
    "std": {"type": "object", "additionalProperties": _NUMBER,
            "description": "standard deviation sqrt(covariance diagonal) by name"},
    "status": _described("0 ok, 1 warn, 2 error", "integer"),
    "status_message": _described("why warn or error", "string"),
}, ("t",))

EVENT_SCHEMA = _object("nanopos.StageEvent", {
    "t": _described("header stamp, s"),
    "sample": _described("sample index at which it took effect", "integer"),
    "event": _described("payload_on | payload_off | fault | ...", "string"),
    "value": _NUMBER,
    "detail": _described("free text", "string"),
}, ("t", "event"))


def stamp_seconds(stamp: Any) -> float:
    """A builtin_interfaces/Time as seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def stamp_nanoseconds(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (Foxglove log time)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def statistics_record(msg: Any) -> dict[str, Any]:
    """A LoopStatistics message as a JSON record."""
    record: dict[str, Any] = {"t": stamp_seconds(msg.header.stamp), "mode": str(msg.mode),
                              "safe_state": bool(msg.safe_state)}
    for name in _STATISTICS_FIELDS:
        record[name] = int(getattr(msg, name))
    for name in ("samples_per_second", "frame_compute_time_mean_s", "frame_compute_time_max_s"):
        value = _finite(getattr(msg, name))
        if value is not None:
            record[name] = value
    return record


def estimates_record(msg: Any) -> dict[str, Any]:
    """A ParameterEstimates message as a JSON record (non-finite numbers left out or null)."""
    names = [str(n) for n in msg.names]
    values = [_finite(v) for v in msg.values]
    covariance = [_finite(v) for v in msg.covariance_diagonal]
    std = {name: math.sqrt(c) for name, c in zip(names, covariance, strict=False) if c is not None and c >= 0}
    return {"t": stamp_seconds(msg.header.stamp), "sample": int(msg.sample), "method": str(msg.method),
            "names": names, "units": [str(u) for u in msg.units], "values": values,
            "estimates": {name: v for name, v in zip(names, values, strict=False) if v is not None},
            "std": std, "status": int(msg.status), "status_message": str(msg.status_message)}


def event_record(msg: Any) -> dict[str, Any]:
    """A StageEvent message as a JSON record."""
    record: dict[str, Any] = {"t": stamp_seconds(msg.header.stamp), "sample": int(msg.sample),
                              "event": str(msg.event), "detail": str(msg.detail)}
    value = _finite(msg.value)
    if value is not None:
        record["value"] = value
    return record
