"""Feed-forward, RC and MRAC nodes in running composed loops, observed over DDS from this process.

- hysteresis_compensator (feed-forward) + di_controller on the Table 2.1 stage with Coleman–Hodgdon
  hysteresis: per-frame /x/hysteresis and /x/estimates, and the recorded measurement equals the
  ClosedLoop kernel run with the same seed;
- rc_controller: a period change is applied through set_period (also when it follows the
  trajectory's frequency_hz), an over-long period is rejected with the reason and the old value stays;
- mrac_controller on table_6_1_payload: the estimated f0 moves from the no-payload start to the
  stage's value, the status reaches /diagnostics, and a projection shows as WARN.
"""
from __future__ import annotations

import math
import random
import re
import threading
import time
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def ros_session(ros_session):
    """The shared session on a random domain: the consecutive domain ids of test runs that other people
    start at the same time collide (seen here: another run's 100 kHz /x/measurement in this test's domain)."""
    domain = random.SystemRandom().randrange(100, 230)
    ros_session.domain_id = domain
    ros_session.env["ROS_DOMAIN_ID"] = str(domain)
    return ros_session


class Topics:
    """One participant in this process keeping every message of several topics (so that they are
    discovered together), spun by a background thread."""

    def __init__(self, domain_id: int, subscriptions: dict[str, tuple[Any, QoSProfile]]) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("test_topics", context=self.context)
        self.messages: dict[str, list[Any]] = {topic: [] for topic in subscriptions}
        self._lock = threading.Lock()
        self._clients: dict[str, AsyncParameterClient] = {}
        for topic, (msg_type, qos) in subscriptions.items():
            self.node.create_subscription(msg_type, topic, lambda msg, t=topic: self._keep(t, msg), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _keep(self, topic: str, msg: Any) -> None:
        with self._lock:
            self.messages[topic].append(msg)

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def get(self, topic: str) -> list[Any]:
        with self._lock:
            return list(self.messages[topic])

    def set_parameters(self, node: str, **values: Any) -> list[Any]:
        """SetParametersResult of each value, through the node's parameter services (from this participant,
        which stays discovered, unlike a fresh CLI process on a loaded machine)."""
        return self._call(node, lambda client: client.set_parameters(
            [Parameter(name, value=value) for name, value in values.items()])).results

    def get_parameter(self, node: str, name: str) -> Any:
        return parameter_value_to_python(self._call(node, lambda client: client.get_parameters([name])).values[0])

    def _call(self, node: str, request: Any, timeout_s: float = 40.0) -> Any:
        """Send the request, and again every 5 s without an answer: wait_for_services only sees the request
        topic matched, a response sent before its return path is matched is lost (requests here are idempotent)."""
        client = self._clients.get(node)
        if client is None:
            client = self._clients[node] = AsyncParameterClient(self.node, node)
        assert client.wait_for_services(timeout_sec=timeout_s), f"no parameter services of {node}"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            future = request(client)
            resend = time.monotonic() + 5.0
            while not future.done() and time.monotonic() < min(resend, deadline):
                time.sleep(0.02)
            if future.done():
                return future.result()
        raise AssertionError(f"no answer from {node} within {timeout_s} s (graph: {self.node.get_node_names()})")

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _diagnostics(messages: list[Any], name: str) -> list[Any]:
    return [s for m in messages for s in m.status if s.name == name]


def _wait_finished(process: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while process.alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not process.alive(), f"the loop did not finish:\n{process.output()}"
    assert process.process.returncode == 0, process.output()


# ---------------------------------------------------------------------------------------------
# hysteresis compensation (feed-forward) + DI
# ---------------------------------------------------------------------------------------------
CH2_FS = 50e3
CH2_SAMPLES = 5000  # 0.1 s at 50 kHz: 50 frames
CH2_SEED = 3
CH2_DI_GAIN = 2e8  # V/(m s): stable DI on table_2_1 (Table 3.6's 6.68e10 is for table_3_1; >~6e8 is unstable)
CH2_PARAMS = f"""\
/**:
  ros__parameters:
    nodes: [stage, trajectory, hysteresis_compensator, di_controller]
    duration_s: {CH2_SAMPLES / CH2_FS!r}
    wait_for_subscriptions: 1
    preset: table_2_1
    plant_preset: table_2_1
    sample_rate_hz: {CH2_FS!r}
    seed: {CH2_SEED}
    hysteresis_enabled: true
    hysteresis_set: 5um_5hz
    amplitude_m: 5.0e-6
    frequency_hz: 20.0
/di_controller:
  ros__parameters:
    integral_gain: {CH2_DI_GAIN!r}
"""


def _kernel_hysteresis_run() -> dict[str, Any]:
    """The same loop stepped by ClosedLoop in this process: measurement, the compensator's d̂_u
    (as the node computes it), the stage's true d_u, and the estimates at each frame end."""
    from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
    from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation, HysteresisCompensationParams
    from nanopos_plant.loop import ClosedLoop, LoopFrame
    from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
    from nanopos_plant.models.presets import get_preset
    from nanopos_plant.models.stage import SimulatedStage
    from nanopos_plant.models.trajectories import ModifiedTriangle

    dc_gain = float(get_preset("table_2_1").model.dc_gain())
    truth = ColemanHodgdon(table_2_1_params("5um_5hz").on_stage(dc_gain))
    true_du: list[float] = []

    class Recorded:
        def reset(self) -> None:
            truth.reset()

        def step(self, u: float, dt: float) -> float:
            d = truth.step(u, dt)
            true_du.append(d)
            return d

    stage = SimulatedStage("table_2_1", CH2_FS, seed=CH2_SEED, input_nonlinearities=[Recorded()])  # type: ignore[list-item]
    law = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(
        table_2_1_params("5um_5hz").on_stage(dc_gain)), CH2_FS)
    estimated: list[float] = []

    class Compensator:
        sample_rate_hz = CH2_FS
        measurement_channels = ("displacement",)

        def reset(self) -> None:
            law.reset()

        def step(self, reference: Any, measurement: Any) -> float:
            u = law.step(reference, measurement)
            est = law.estimates()
            estimated.append((est["c"] * u + est["eta_h"]) / est["gain"] - u)
            return u

    di = DampingIntegral(DampingIntegralParams(CH2_DI_GAIN, 2150.0), CH2_FS)  # Table 3.6 cut-off (node default)
    trajectory = ModifiedTriangle(5e-6, 20.0, CH2_FS, 0.9, 2)  # the trajectory node's defaults
    loop = ClosedLoop(stage, trajectory, feedforward=[Compensator()], feedback=[di], frame_size=100)
    frames, alphas = [], []
    for _ in range(CH2_SAMPLES // 100):
        frames.append(loop.run_frame())
        alphas.append(law.estimates()["alpha"])
    record = LoopFrame.concatenate(frames)
    return {"displacement": record.displacement, "true_displacement": record.true_displacement,
            "error": record.error, "estimated_du": np.array(estimated), "true_du": np.array(true_du),
            "alpha": np.array(alphas)}


def test_hysteresis_compensator_with_di_publishes_state_and_estimates_and_equals_the_kernel(ros_session, tmp_path):
    from nanopos_msgs.msg import HysteresisState, ParameterEstimates, StageMeasurementFrame
    from nanopos_plant.nodes import frames, topics

    params = tmp_path / "ch2.yaml"
    params.write_text(CH2_PARAMS)
    listener = Topics(ros_session.domain_id, {
        "/x/hysteresis": (HysteresisState, topics.frame_qos()),
        "/x/estimates": (ParameterEstimates, topics.frame_qos()),
        "/x/measurement": (StageMeasurementFrame, topics.frame_qos()),
    })
    try:
        process = ros_session.start_node("nanopos_bringup", "loop", "--params-file", str(params))
        _wait_finished(process, 45)
        n_frames = CH2_SAMPLES // 100
        assert ros_session.wait_until(lambda: len(listener.get("/x/measurement")) >= n_frames, 10)
        # the stage waited for the measurement subscription; the other two of the same participant are
        # usually matched by then too, but discovery gives no guarantee: allow a few early frames missed
        assert ros_session.wait_until(lambda: len(listener.get("/x/hysteresis")) >= n_frames - 5, 10)
        measurement = sorted((frames.measurement_from_msg(m) for m in listener.get("/x/measurement")),
                             key=lambda f: f.first_sample)
        states = {int(m.first_sample): m for m in listener.get("/x/hysteresis")}
        estimates = {int(m.sample): m for m in listener.get("/x/estimates")}
    finally:
        listener.close()
    kernel = _kernel_hysteresis_run()

    composed = np.concatenate([f.displacement for f in measurement])
    assert measurement[0].first_sample == 0 and len(composed) == CH2_SAMPLES
    scale = float(np.max(np.abs(kernel["displacement"])))
    # the same float operations in the same order (feed-forward, then feedback, then the stage)
    assert np.max(np.abs(composed - kernel["displacement"])) <= 1e-12 * scale

    for k0, state in states.items():
        du = frames.from_msg_array(state.disturbance)
        assert len(du) == 100 and state.sample_rate_hz == CH2_FS
        np.testing.assert_allclose(du, kernel["estimated_du"][k0:k0 + 100], rtol=0, atol=1e-12)  # same numbers
        assert state.alpha == kernel["alpha"][k0 // 100] and state.beta > 0 and state.linear_gain > 0
    assert len(estimates) >= len(states) - 5
    k0 = max(k for k in states if k + 99 in estimates)
    last = estimates[k0 + 99]  # the estimates of a frame hold for its last sample
    assert last.method == "hysteresis_rls" and list(last.names) == ["alpha", "beta", "gamma", "gain", "c"]
    assert list(last.units) == ["1/V", "m/V", "m/V^2", "m/V", "m/V"]
    assert last.status == ParameterEstimates.STATUS_OK, last.status_message
    values, variances = frames.from_msg_array(last.values), frames.from_msg_array(last.covariance_diagonal)
    assert values[0] == states[k0].alpha and values[3] == states[k0].linear_gain
    assert np.all(variances[:4] > 0) and math.isnan(variances[4])
    # d̂_u follows the stage's true disturbance: 0.98 measured (not 1: the estimates adapt away from
    # the true set during the start-up, and the compensator sees only its own command, not DI's)
    assert np.corrcoef(kernel["estimated_du"], kernel["true_du"])[0, 1] > 0.95
    # and the loop tracks: the 5 µm, 20 Hz triangle within 1 µm (0.53 µm measured over the run)
    assert np.max(np.abs(kernel["error"])) < 1e-6


# ---------------------------------------------------------------------------------------------
# repetitive control
# ---------------------------------------------------------------------------------------------
def test_rc_period_changes_go_through_set_period_and_an_over_long_period_is_rejected(ros_session):
    from nanopos_msgs.msg import ActuationFrame
    from nanopos_plant.nodes import topics

    listener = Topics(ros_session.domain_id, {"/x/actuation": (ActuationFrame, topics.frame_qos())})
    try:
        loop = ros_session.start_node(
            "nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, rc_controller]", "-p", "preset:=table_4_1",
            "-p", "sample_rate_hz:=100000.0", "-p", "frequency_hz:=25.0", "-p", "amplitude_m:=5.0e-6",
            "-p", "reference_period_s:=0.04", "-p", "follow_trajectory:=/trajectory",
            # paced at 5 frames/s (the Python RC law takes ~40 ms of CPU per 1 ms frame): the process idles
            # between frames, so its services answer at once and the CLI/DDS discovery keeps up on a loaded machine
            "-p", "real_time_factor:=0.005")
        assert loop.wait_for_output("composed loop running", 30), loop.output()
        assert "delay line 3969.229 samples" in loop.output()  # (0.04 s − τ_δ 3.07709e-4 s)·100 kHz

        assert listener.set_parameters("/rc_controller", reference_period_s=0.025)[0].successful
        assert loop.wait_for_output("delay line 2469.229 samples", 10), loop.output()
        applied = re.search(r"\[rc_controller\]: applied at sample (\d+):", loop.output())
        assert applied and int(applied.group(1)) % 100 == 0, loop.output()  # at a frame boundary

        # the trajectory's frequency drives the period (follow_trajectory): 50 Hz → 0.02 s
        assert listener.set_parameters("/trajectory", frequency_hz=50.0)[0].successful
        assert loop.wait_for_output("delay line 1969.229 samples", 10), loop.output()

        rejected = listener.set_parameters("/rc_controller", reference_period_s=0.08)[0]
        assert not rejected.successful
        assert rejected.reason.startswith("reference_period_s 0.08 s exceeds max_period_s 0.05 s"), rejected.reason
        unstable = listener.set_parameters("/rc_controller", wt_gain=3.0)[0]
        assert not unstable.successful
        assert re.fullmatch(r"wt_gain 3 makes the RC loop on table_4_1 fail the stability condition \(4\.9\): "
                            r"\|\|Q - T R\|\|_inf = [0-9.]+ >= 1", unstable.reason), unstable.reason
        assert listener.get_parameter("/rc_controller", "reference_period_s") == 0.02  # the old value stays
        assert listener.get_parameter("/rc_controller", "wt_gain") == 0.45
        # and the loop runs on: actuation frames keep coming after the rejections
        count = len(listener.get("/x/actuation"))
        assert ros_session.wait_until(lambda: len(listener.get("/x/actuation")) > count + 2, 10)
        assert loop.alive()
    finally:
        listener.close()


# ---------------------------------------------------------------------------------------------
# MRAC
# ---------------------------------------------------------------------------------------------
MRAC_SAMPLES = 12000  # 0.3 s at 40 kHz


def test_mrac_estimates_approach_the_payload_stage_and_status_reaches_diagnostics(ros_session):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from nanopos_msgs.msg import ParameterEstimates, StageMeasurementFrame
    from nanopos_plant.models.presets import get_preset
    from nanopos_plant.nodes import frames, topics

    listener = Topics(ros_session.domain_id, {
        "/x/estimates": (ParameterEstimates, topics.frame_qos()),
        "/diagnostics": (DiagnosticArray, QoSProfile(depth=100)),
        "/x/measurement": (StageMeasurementFrame, topics.frame_qos()),  # what the stage waits for
    })
    try:
        loop = ros_session.start_node(
            "nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, mrac_controller]",
            "-p", "preset:=table_6_1_payload", "-p", "sample_rate_hz:=40000.0", "-p", "frequency_hz:=50.0",
            "-p", "amplitude_m:=3.0e-6", "-p", "linear_fraction:=1.0", "-p", "real_time_factor:=0.05",
            "-p", "wait_for_subscriptions:=1")
        assert loop.wait_for_output("composed loop running", 30), loop.output()
        done = ros_session.wait_until(
            lambda: any(m.sample >= MRAC_SAMPLES for m in listener.get("/x/estimates")), 40)
        assert done, (f"{len(listener.get('/x/estimates'))} estimates, {len(listener.get('/x/measurement'))} "
                      f"measurement frames received\n{loop.output()[-3000:]}")
        received = sorted(listener.get("/x/estimates"), key=lambda m: m.sample)
        first, last = received[0], received[-1]
        assert last.method == "mrac" and list(last.names) == ["b0", "a1", "a0", "f0_hz", "zeta", "dc_gain"]
        assert list(last.units) == ["m/(s^2 V)", "1/s", "1/s^2", "Hz", "-", "m/V"]
        values, variances = frames.from_msg_array(last.values), frames.from_msg_array(last.covariance_diagonal)
        mode = get_preset("table_6_1_payload").model.modes[0]
        f0_true = mode.natural_frequency / (2 * math.pi)  # 677 Hz (Table 6.1 with payload)
        # the adaptive law starts at the no-payload 744 Hz (§6.5.2), 10 % above the stage; the stage waited
        # for this participant, so the first frames arrive (a few may be missed: 725 Hz after 5 frames)
        assert first.sample < 1000, first.sample
        assert frames.from_msg_array(first.values)[3] > 1.03 * f0_true
        # on the linear one-mode stage a0 converges to the truth within 0.3 % in 0.1 s (675.6 vs 677.1 Hz
        # measured); 1 % leaves room for the seed's noise, far below the 10 % the run starts from
        assert abs(values[3] - f0_true) < 0.01 * f0_true, values
        assert values[4] == pytest.approx(values[1] / (2 * math.sqrt(values[2])), rel=1e-12)
        assert np.all(np.isfinite(variances)) and np.all(variances > 0)
        assert last.status == ParameterEstimates.STATUS_OK, last.status_message
        ok = ros_session.wait_until(lambda: [s for s in _diagnostics(listener.get("/diagnostics"),
                                                                     "/mrac_controller")
                                             if s.level == DiagnosticStatus.OK and "MRAC adaptive" in s.message], 10)
        assert ok, [s.message for s in _diagnostics(listener.get("/diagnostics"), "/mrac_controller")]
        keys = {kv.key for kv in ok[-1].values}
        assert {"updates", "rejected_updates", "projected_samples", "theta_p_in_use"} <= keys

        # a projection box that excludes the truth (a0 >= 2e7 1/s² > 1.81e7): WARN, last good law kept
        bounds = [float(v) for v in listener.get_parameter("/mrac_controller", "bounds_lower")]
        bounds[2] = 2.0e7
        result = listener.set_parameters("/mrac_controller", bounds_lower=bounds)[0]
        assert result.successful, result.reason
        warned = ros_session.wait_until(lambda: [m for m in listener.get("/x/estimates")
                                                 if m.status == ParameterEstimates.STATUS_WARN], 20)
        assert warned, loop.output()
        assert "projected to its bounds" in warned[-1].status_message
        assert "keeps its last good parameters" in warned[-1].status_message
        diag = ros_session.wait_until(lambda: [s for s in _diagnostics(listener.get("/diagnostics"),
                                                                       "/mrac_controller")
                                               if s.level == DiagnosticStatus.WARN], 10)
        assert diag and "projected" in diag[-1].message
        assert loop.alive()
    finally:
        listener.close()

