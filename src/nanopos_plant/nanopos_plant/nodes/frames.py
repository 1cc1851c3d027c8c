"""Frames: nanopos_msgs messages <-> float64 numpy arrays, and the sim-time stamps k / fs.

A frame carries N consecutive samples of one signal set from sample k0 on (ARCHITECTURE.md). On
the numpy side a frame is a frozen dataclass of contiguous float64 arrays; on the message side
the float64[] fields are filled from `array.array('d')` (a buffer copy, no per-element Python
work, and never an int in a float field). Reading back gives float64 arrays equal bit for bit.
"""
from __future__ import annotations

import array
from dataclasses import dataclass, fields
from fractions import Fraction
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from numpy.typing import ArrayLike, NDArray
from rosgraph_msgs.msg import Clock

from nanopos_msgs.msg import ActuationFrame, ReferenceFrame, StageMeasurementFrame
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, ReferenceSample, StageSample

FloatArray = NDArray[np.float64]


def as_float_array(values: ArrayLike) -> FloatArray:
    """A contiguous 1-D float64 copy of `values`."""
    out = np.array(values, dtype=np.float64, copy=True).reshape(-1)
    return np.ascontiguousarray(out)


def to_msg_array(values: ArrayLike) -> array.array:
    """float64 values as the array.array('d') a float64[] message field takes without conversion."""
    data = array.array("d")
    data.frombytes(np.ascontiguousarray(values, dtype=np.float64).reshape(-1).tobytes())
    return data


def from_msg_array(values: Any) -> FloatArray:
    """A float64[] message field (array.array('d') or a sequence) as a float64 numpy copy."""
    if isinstance(values, array.array) and values.typecode == "d":
        return np.frombuffer(values, dtype=np.float64).copy()
    return as_float_array(values)


def stamp(k: int, sample_rate_hz: float) -> Time:
    """t_k = k / fs as a builtin_interfaces/Time, rounded to the nanosecond (exact arithmetic)."""
    total_ns = stamp_nanoseconds(k, sample_rate_hz)
    return Time(sec=int(total_ns // 10**9), nanosec=int(total_ns % 10**9))


def stamp_nanoseconds(k: int, sample_rate_hz: float) -> int:
    """t_k = k / fs in integer nanoseconds, rounded half to even (exact arithmetic)."""
    if k < 0:
        raise ValueError(f"sample index must be >= 0, got {k}")
    rate = float(sample_rate_hz)
    whole = int(rate)
    if whole == rate and whole > 0:
        # An integral fs (the usual case): the same rounding (half to even) in integer arithmetic,
        # ~10x faster than Fraction; the lockstep stamps every sample.
        total_ns, rest = divmod(int(k) * 10**9, whole)
        if 2 * rest > whole or (2 * rest == whole and total_ns & 1):
            total_ns += 1
    else:
        total_ns = round(Fraction(int(k)) * 10**9 / Fraction(rate))
    return int(total_ns)


def _write_stamp(time_msg: Time, k: int, sample_rate_hz: float) -> None:
    """Set an existing builtin_interfaces/Time to t_k in place."""
    total_ns = stamp_nanoseconds(k, sample_rate_hz)
    time_msg.sec, time_msg.nanosec = total_ns // 10**9, total_ns % 10**9


def clock_message(k: int, sample_rate_hz: float) -> Clock:
    """/clock at t_k = k / fs."""
    return Clock(clock=stamp(k, sample_rate_hz))


class _FrameArrays:
    """Shared checks: every array field has the same length."""

    first_sample: int
    sample_rate_hz: float

    def __post_init__(self) -> None:
        lengths = {f.name: len(getattr(self, f.name)) for f in fields(self)  # type: ignore[arg-type]
                   if f.name not in ("first_sample", "sample_rate_hz")}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"{type(self).__name__}: arrays of different lengths {lengths}")
        if self.first_sample < 0:
            raise ValueError(f"first_sample must be >= 0, got {self.first_sample}")
        if not self.sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz}")

    def __len__(self) -> int:
        for f in fields(self):  # type: ignore[arg-type]
            if f.name not in ("first_sample", "sample_rate_hz"):
                return len(getattr(self, f.name))
        return 0

    @property
    def end_sample(self) -> int:
        """k0 + N, the first sample of the next frame."""
        return self.first_sample + len(self)


@dataclass(frozen=True)
class ReferenceArrays(_FrameArrays):
    """r, ṙ, r̈ for samples k0 .. k0 + N - 1 (m, m/s, m/s²)."""

    first_sample: int
    sample_rate_hz: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray

    def sample(self, i: int) -> ReferenceSample:
        """The i-th sample of the frame (sample index first_sample + i)."""
        return ReferenceSample(float(self.position[i]), float(self.velocity[i]), float(self.acceleration[i]))


@dataclass(frozen=True)
class MeasurementArrays(_FrameArrays):
    """The stage's instrumentation channels for N samples (StageSample fields, SI units)."""

    first_sample: int
    sample_rate_hz: float
    displacement: FloatArray
    force_voltage: FloatArray
    charge: FloatArray
    shunt_voltage: FloatArray
    applied_voltage: FloatArray
    true_displacement: FloatArray

    def sample(self, i: int) -> StageSample:
        """The i-th sample as a StageSample."""
        return StageSample(**{name: float(getattr(self, name)[i]) for name in MEASUREMENT_CHANNELS})

    @classmethod
    def from_samples(cls, first_sample: int, sample_rate_hz: float,
                     samples: list[StageSample]) -> MeasurementArrays:
        """Frame of consecutive StageSamples."""
        return cls(first_sample, float(sample_rate_hz), **{
            name: np.fromiter((getattr(s, name) for s in samples), dtype=np.float64, count=len(samples))
            for name in MEASUREMENT_CHANNELS})


@dataclass(frozen=True)
class ActuationArrays(_FrameArrays):
    """Controller outputs for N samples: total u, its feed-forward part, the DAC output (V).

    `dac_voltage` is the quantised DAC value (u / amplifier gain) where the publisher knows it
    (the stage and the composed loop); a controller in its own process publishes u / gain
    unquantised, since the quantisation happens in the stage.
    """

    first_sample: int
    sample_rate_hz: float
    control_voltage: FloatArray
    feedforward_voltage: FloatArray
    dac_voltage: FloatArray


def reference_to_msg(frame: ReferenceArrays) -> ReferenceFrame:
    msg = ReferenceFrame(first_sample=int(frame.first_sample), sample_rate_hz=float(frame.sample_rate_hz))
    msg.header.stamp = stamp(frame.first_sample, frame.sample_rate_hz)
    msg.position = to_msg_array(frame.position)
    msg.velocity = to_msg_array(frame.velocity)
    msg.acceleration = to_msg_array(frame.acceleration)
    return msg


def reference_from_msg(msg: ReferenceFrame) -> ReferenceArrays:
    return ReferenceArrays(int(msg.first_sample), float(msg.sample_rate_hz), from_msg_array(msg.position),
                           from_msg_array(msg.velocity), from_msg_array(msg.acceleration))


def measurement_to_msg(frame: MeasurementArrays) -> StageMeasurementFrame:
    msg = StageMeasurementFrame(first_sample=int(frame.first_sample), sample_rate_hz=float(frame.sample_rate_hz))
    msg.header.stamp = stamp(frame.first_sample, frame.sample_rate_hz)
    for name in MEASUREMENT_CHANNELS:
        setattr(msg, name, to_msg_array(getattr(frame, name)))
    return msg


def measurement_from_msg(msg: StageMeasurementFrame) -> MeasurementArrays:
    return MeasurementArrays(int(msg.first_sample), float(msg.sample_rate_hz),
                             **{name: from_msg_array(getattr(msg, name)) for name in MEASUREMENT_CHANNELS})


def actuation_to_msg(frame: ActuationArrays) -> ActuationFrame:
    msg = ActuationFrame(first_sample=int(frame.first_sample), sample_rate_hz=float(frame.sample_rate_hz))
    msg.header.stamp = stamp(frame.first_sample, frame.sample_rate_hz)
    msg.control_voltage = to_msg_array(frame.control_voltage)
    msg.feedforward_voltage = to_msg_array(frame.feedforward_voltage)
    msg.dac_voltage = to_msg_array(frame.dac_voltage)
    return msg


def actuation_from_msg(msg: ActuationFrame) -> ActuationArrays:
    return ActuationArrays(int(msg.first_sample), float(msg.sample_rate_hz), from_msg_array(msg.control_voltage),
                           from_msg_array(msg.feedforward_voltage), from_msg_array(msg.dac_voltage))


# -- one-sample messages of the distributed lockstep ---------------------------------------------
def measurement_sample_msg(k: int, sample_rate_hz: float, sample: StageSample) -> StageMeasurementFrame:
    """y_k as a 1-sample StageMeasurementFrame."""
    msg = StageMeasurementFrame(first_sample=int(k), sample_rate_hz=float(sample_rate_hz))
    msg.header.stamp = stamp(k, sample_rate_hz)
    for name in MEASUREMENT_CHANNELS:
        setattr(msg, name, array.array("d", (float(getattr(sample, name)),)))
    return msg


def sample_from_measurement_msg(msg: StageMeasurementFrame, i: int = 0) -> StageSample:
    """The i-th sample of a measurement frame as a StageSample."""
    return StageSample(*[float(getattr(msg, name)[i]) for name in MEASUREMENT_CHANNELS])  # the fields' order


def actuation_sample_msg(k: int, sample_rate_hz: float, control_voltage: float, feedforward_voltage: float,
                         dac_voltage: float) -> ActuationFrame:
    """u_k as a 1-sample ActuationFrame."""
    msg = ActuationFrame(first_sample=int(k), sample_rate_hz=float(sample_rate_hz))
    msg.header.stamp = stamp(k, sample_rate_hz)
    msg.control_voltage = array.array("d", (float(control_voltage),))
    msg.feedforward_voltage = array.array("d", (float(feedforward_voltage),))
    msg.dac_voltage = array.array("d", (float(dac_voltage),))
    return msg


class MeasurementSampleWriter:
    """y_k as a 1-sample StageMeasurementFrame, filling one message object in place.

    What the stage publishes every lockstep sample: the generated message constructor and its
    field setters cost ~10 us per message here, writing the values into the message's own
    one-element arrays ~1 us. `publish` copies the message, so reuse is safe; the message
    returned is overwritten by the next call (republish it before that, never keep it).
    """

    def __init__(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = float(sample_rate_hz)
        self.msg = measurement_sample_msg(0, self.sample_rate_hz, StageSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        self._arrays = [(name, getattr(self.msg, name)) for name in MEASUREMENT_CHANNELS]

    def __call__(self, k: int, sample: StageSample) -> StageMeasurementFrame:
        msg = self.msg
        msg.first_sample = int(k)
        _write_stamp(msg.header.stamp, k, self.sample_rate_hz)
        for name, values in self._arrays:
            values[0] = getattr(sample, name)  # array('d'): stored as a double whatever the type
        return msg


class ActuationSampleWriter:
    """u_k as a 1-sample ActuationFrame, filling one message object in place (see
    MeasurementSampleWriter: the returned message is overwritten by the next call)."""

    def __init__(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = float(sample_rate_hz)
        self.msg = actuation_sample_msg(0, self.sample_rate_hz, 0.0, 0.0, 0.0)
        self._u, self._u_ff, self._dac = self.msg.control_voltage, self.msg.feedforward_voltage, self.msg.dac_voltage

    def __call__(self, k: int, control_voltage: float, feedforward_voltage: float,
                 dac_voltage: float) -> ActuationFrame:
        msg = self.msg
        msg.first_sample = int(k)
        _write_stamp(msg.header.stamp, k, self.sample_rate_hz)
        self._u[0], self._u_ff[0], self._dac[0] = control_voltage, feedforward_voltage, dac_voltage
        return msg
