"""Every nanopos_msgs type survives a CDR serialize/deserialize round trip (issue 2 item 3)."""
import math

import pytest

pytest.importorskip("nanopos_msgs", reason="nanopos_msgs is built by `make setup`")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from nanopos_msgs.msg import (  # noqa: E402
    ActuationFrame,
    HysteresisState,
    LoopDisplay,
    LoopStatistics,
    ParameterEstimates,
    ReferenceFrame,
    StageEvent,
    StageMeasurementFrame,
)
from nanopos_msgs.srv import RequestStageEvent  # noqa: E402

N = 100


def _ramp(scale: float) -> list[float]:
    return [scale * (k - N / 2) for k in range(N)]


def _frame_header(message):
    message.header.stamp.sec = 3
    message.header.stamp.nanosec = 250_000
    message.header.frame_id = "x"
    return message


SAMPLES = [
    _frame_header(ReferenceFrame(first_sample=300_000, sample_rate_hz=1.0e5, position=_ramp(1e-8),
                                 velocity=_ramp(1e-3), acceleration=_ramp(10.0))),
    _frame_header(StageMeasurementFrame(
        first_sample=7, sample_rate_hz=1.0e5, applied_voltage=_ramp(0.5), displacement=_ramp(1e-8),
        force_voltage=_ramp(1e-3), charge=_ramp(1e-9), shunt_voltage=_ramp(0.1),
        true_displacement=_ramp(1.1e-8))),
    _frame_header(ActuationFrame(first_sample=7, sample_rate_hz=1.0e5, control_voltage=_ramp(0.2),
                                 feedforward_voltage=_ramp(0.1), dac_voltage=_ramp(0.01))),
    _frame_header(ParameterEstimates(
        sample=123456, method="hekf", names=["b0", "a1", "a0"], units=["m/(s^2 V)", "1/s", "1/s^2"],
        values=[0.808, 77.6, 7.06e6], covariance_diagonal=[1e-3, math.nan, 4.0],
        status=ParameterEstimates.STATUS_WARN, status_message="projection active on a1")),
    _frame_header(HysteresisState(first_sample=1, sample_rate_hz=5.0e4, disturbance=_ramp(0.01),
                                  alpha=0.5, beta=0.1, gamma=0.2, linear_gain=1.1e-7)),
    _frame_header(LoopStatistics(mode="composed", samples=10**9, frames=10**7, overruns=1, dac_saturations=2,
                                 amplifier_saturations=3, adc_saturations=4, rejected_samples=5, watchdog_trips=6,
                                 safe_state=True, samples_per_second=1.5e5, frame_compute_time_mean_s=6e-4,
                                 frame_compute_time_max_s=2e-3)),
    _frame_header(StageEvent(sample=500_000, event="payload_off", value=0.0, detail="24.75 g removed")),
    _frame_header(LoopDisplay(sample_rate_hz=1.0e5, sample=[0, 500, 2**40], position=[1e-8, 2e-8, 3e-8],
                              velocity=[1e-3, 0.0, -1e-3], displacement=[1e-8, 2e-8, 3e-8],
                              true_displacement=[1.1e-8, 2.1e-8, 3.1e-8], control_voltage=[],
                              feedforward_voltage=[], applied_voltage=[0.5, 1.0, 1.5], force_voltage=[1e-3, 2e-3, 3e-3],
                              charge=[1e-9, 2e-9, 3e-9])),
    RequestStageEvent.Request(event="payload_on", value=1.0),
    RequestStageEvent.Response(accepted=False, message="unknown event 'x'", sample=42),
]


def _equal(a, b) -> bool:
    if hasattr(a, "get_fields_and_field_types"):
        return all(_equal(getattr(a, f), getattr(b, f)) for f in a.get_fields_and_field_types())
    if hasattr(a, "__len__") and not isinstance(a, (str, bytes)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


@pytest.mark.parametrize("message", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_keeps_every_field(message):
    data = serialize_message(message)
    back = deserialize_message(data, type(message))
    assert _equal(message, back)


def test_int_in_float_field_is_an_error_with_field_checks():
    # The trap of these wheels: ints in float fields serialise to garbage unless checked.
    import os

    assert os.environ.get("ROS_PYTHON_CHECK_FIELDS") == "1"
    with pytest.raises((AssertionError, TypeError)):
        ReferenceFrame(sample_rate_hz=100000)
