"""Frames: numpy -> message -> CDR bytes -> message -> numpy gives the same float64 arrays."""
import numpy as np
import pytest

pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from nanopos_msgs.msg import ActuationFrame, ReferenceFrame, StageMeasurementFrame  # noqa: E402
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, StageSample  # noqa: E402
from nanopos_plant.nodes import frames  # noqa: E402


def _values(rng: np.random.Generator, n: int) -> np.ndarray:
    # mix of scales seen in the loop (nm displacements, 100 V, pC charges) and awkward values
    v = rng.standard_normal(n) * np.logspace(-12, 2, n)
    v[:3] = [0.0, -0.0, np.nextafter(1.0, 2.0)]
    return v


def test_reference_frame_round_trip_is_bit_exact():
    rng = np.random.default_rng(1)
    ref = frames.ReferenceArrays(12300, 100e3, _values(rng, 100), _values(rng, 100), _values(rng, 100))
    msg = deserialize_message(serialize_message(frames.reference_to_msg(ref)), ReferenceFrame)
    back = frames.reference_from_msg(msg)
    assert back.first_sample == 12300 and back.sample_rate_hz == 100e3 and len(back) == 100
    for name in ("position", "velocity", "acceleration"):
        got = getattr(back, name)
        assert got.dtype == np.float64
        assert got.tobytes() == getattr(ref, name).tobytes()  # bit for bit, signed zero included
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 123_000_000


def test_measurement_and_actuation_round_trip_is_bit_exact():
    rng = np.random.default_rng(2)
    meas = frames.MeasurementArrays(7, 50e3, **{c: _values(rng, 64) for c in MEASUREMENT_CHANNELS})
    back = frames.measurement_from_msg(
        deserialize_message(serialize_message(frames.measurement_to_msg(meas)), StageMeasurementFrame))
    for name in MEASUREMENT_CHANNELS:
        assert getattr(back, name).tobytes() == getattr(meas, name).tobytes()
    assert back.sample(5) == meas.sample(5)
    act = frames.ActuationArrays(7, 50e3, _values(rng, 64), _values(rng, 64), _values(rng, 64))
    back_act = frames.actuation_from_msg(
        deserialize_message(serialize_message(frames.actuation_to_msg(act)), ActuationFrame))
    for name in ("control_voltage", "feedforward_voltage", "dac_voltage"):
        assert getattr(back_act, name).tobytes() == getattr(act, name).tobytes()


def test_one_sample_lockstep_messages_carry_exact_values():
    sample = StageSample(1.2345678901234567e-8, 0.1, 3e-12, -0.5, 109.99999999999999, np.pi * 1e-8)
    msg = deserialize_message(serialize_message(frames.measurement_sample_msg(99, 1e5, sample)),
                              StageMeasurementFrame)
    assert msg.first_sample == 99 and frames.sample_from_measurement_msg(msg) == sample
    act = deserialize_message(serialize_message(frames.actuation_sample_msg(99, 1e5, 1.0 / 3.0, 0.0, 1.0 / 60.0)),
                              ActuationFrame)
    assert act.control_voltage[0] == 1.0 / 3.0 and act.dac_voltage[0] == 1.0 / 60.0


def test_stamps_are_k_over_fs_exactly():
    assert frames.stamp(3, 3.0) == frames.stamp(1, 1.0)
    t = frames.stamp(1_000_000_001, 100e3)  # 10000.00001 s
    assert (t.sec, t.nanosec) == (10000, 10_000)
    assert frames.clock_message(50, 40e3).clock.nanosec == 1_250_000


def _wire(msg):
    """The message as a reader gets it (serialised and read back). Raw CDR bytes are not compared:
    the alignment padding before the float64 arrays is left uninitialised by the serialiser (seen:
    4 bytes differing between two serialisations of equal messages in one full-suite run)."""
    return deserialize_message(serialize_message(msg), type(msg))


def test_sample_writers_reuse_one_message_and_equal_the_constructed_ones():
    """The lockstep's in-place writers give the messages of the constructor helpers, sample after sample."""
    y_writer = frames.MeasurementSampleWriter(100e3)
    u_writer = frames.ActuationSampleWriter(100e3)
    for k in (0, 7, 123_456_789):
        sample = StageSample(1e-9 * k, -0.5, 2e-7, 0.25, 3.0 + k, 1.5e-9)
        msg = y_writer(k, sample)
        assert msg is y_writer.msg
        expected = frames.measurement_sample_msg(k, 100e3, sample)
        assert msg == expected and _wire(msg) == _wire(expected)
        assert len(serialize_message(msg)) == len(serialize_message(expected))
        u = u_writer(k, 1.0 / 3.0, 0.0, 1.0 / 60.0)
        expected_u = frames.actuation_sample_msg(k, 100e3, 1.0 / 3.0, 0.0, 1.0 / 60.0)
        assert u == expected_u and _wire(u) == _wire(expected_u)
    assert y_writer(1, StageSample(0, 0, 0, 0, 1, 0)).applied_voltage[0] == 1.0  # ints stored as doubles


def test_integer_rate_stamps_round_like_the_exact_fraction():
    """The integer fast path of an integral fs rounds half to even, as round(Fraction) does."""
    from fractions import Fraction

    rng = np.random.default_rng(3)
    for fs in (3.0, 7.0, 48e3, 100e3, 2e9, 3e9):  # 2e9, 3e9: exact halves and thirds of a nanosecond
        for k in [0, 1, 2, 3, 5, *rng.integers(0, 10**12, 200).tolist()]:
            exact = round(Fraction(int(k)) * 10**9 / Fraction(fs))
            assert frames.stamp_nanoseconds(int(k), fs) == exact, (k, fs)
    assert frames.stamp(1, 2e9).nanosec == 0 and frames.stamp(3, 2e9).nanosec == 2  # 0.5 -> 0, 1.5 -> 2


def test_arrays_of_different_lengths_are_rejected():
    with pytest.raises(ValueError, match="different lengths"):
        frames.ReferenceArrays(0, 1e3, np.zeros(3), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="first_sample"):
        frames.ActuationArrays(-1, 1e3, np.zeros(1), np.zeros(1), np.zeros(1))
