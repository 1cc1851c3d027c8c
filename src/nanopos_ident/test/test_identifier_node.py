"""The identifier node: frame-wise core against `identify`, stream faults, parameter changes, and the
node over DDS identifying the Table 5.1 stage from a live open-loop PRBS run."""
from __future__ import annotations

import functools
import json
import math
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from nanopos_ident.frame_identifier import ESTIMATE_NAMES, FrameIdentifier, IdentifierConfig
from nanopos_ident.laws.regressor import derived_with_variance
from nanopos_ident.offline import identify

FS = 10e3
N = 100  # frame size
SOURCE = str(Path(__file__).parent / "stage_frame_source.py")
F0_TABLE_5_1 = math.sqrt(7.06e6) / (2 * math.pi)  # 422.9 Hz: Table 5.1 (payload), the simulated stage's mode


@functools.lru_cache(maxsize=1)
def stage_record() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1.5 s of the Table 5.1 stage driven open loop by the §5.4.2 PRBS: (command u, applied u_a, y_m)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from stage_frame_source import simulate

    from nanopos_ident.reproductions.chapter5 import excitation_trajectory

    data = simulate(1.5, FS, seed=3)
    u = excitation_trajectory("prbs", FS).frame(0, data["displacement"].size)[0].astype(float)
    return u, data["applied_voltage"], data["displacement"]


def run_frames(identifier: FrameIdentifier, u: np.ndarray, y: np.ndarray, k_start: int = 0):
    estimate = None
    for k0 in range(0, u.size - N + 1, N):
        estimate = identifier.process(k_start + k0, u[k0:k0 + N], y[k0:k0 + N], FS)
    return estimate


@pytest.mark.parametrize("method,input_point", [("rls", "actuator"), ("ekf", "actuator"), ("hekf", "actuator"),
                                                ("hekf", "command"), ("ial", "actuator")])
def test_frames_give_the_numbers_of_identify_on_the_whole_record(method: str, input_point: str) -> None:
    u_cmd, u_act, y = stage_record()
    u = u_cmd if input_point == "command" else u_act
    config = IdentifierConfig(method=method, input_point=input_point)
    tuning = {}
    if method == "ial":  # identify scales Γ to the whole record, the node to its first frame: give Γ
        config = IdentifierConfig(method="ial", ial_adaptive_gain=(2.4e4, 4e11, 1.6e16))
        tuning["params"] = config.law_params()
    estimate = run_frames(FrameIdentifier(config), u, y)
    offline = identify(np.arange(u.size) / FS, u, y, method=method, input_point=input_point,
                       sample_rate_hz=FS, **tuning)
    assert estimate is not None and estimate.sample == u.size - 1
    # same kernels and states carried across frames: equal up to round-off (numba vs numpy order of sums)
    np.testing.assert_allclose(estimate.values[:3], offline.final.theta, rtol=1e-9)
    np.testing.assert_allclose(estimate.covariance_diagonal[:3], offline.final.covariance_diag, rtol=1e-6)
    assert estimate.values[3] == pytest.approx(offline.final.f0_hz, rel=1e-9)


def test_hekf_identifies_the_table_5_1_mode_frame_by_frame() -> None:
    _, u_act, y = stage_record()
    estimate = run_frames(FrameIdentifier(IdentifierConfig(method="hekf", excitation="prbs")), u_act, y)
    assert estimate is not None and estimate.level == "ok", estimate
    values = dict(zip(ESTIMATE_NAMES, estimate.values, strict=True))
    # one-mode simulated stage: after 1.5 s the HEKF sits within noise of the true mode (offline runs
    # land within 0.1 %); 1 % leaves room for the PRBS realisation
    assert values["f0_hz"] == pytest.approx(F0_TABLE_5_1, rel=0.01)
    assert values["zeta"] == pytest.approx(0.0146, rel=0.1)  # Table 5.1; ζ is the least excited parameter
    assert values["dc_gain"] == pytest.approx(0.114e-6, rel=0.03)  # Table 5.1 b0/a0
    assert all(v >= 0 and math.isfinite(v) for v in estimate.covariance_diagonal)


def test_gap_and_out_of_order_frames_restart_the_filters_but_keep_theta() -> None:
    _, u, y = stage_record()
    identifier = FrameIdentifier(IdentifierConfig(method="hekf", excitation="prbs"))
    half = (u.size // 2 // N) * N
    run_frames(identifier, u[:half], y[:half])
    law = identifier.law
    assert law is not None
    theta, cov = law.theta, law.covariance_diag
    identifier.restart_filters()
    np.testing.assert_array_equal(law.theta, theta)  # θ and covariance untouched
    np.testing.assert_array_equal(law.covariance_diag, cov)
    assert not np.any(identifier._filter._u_filter.state)  # the pre-filter states restarted
    # a skipped frame: counted, flagged, and the estimates keep converging afterwards
    estimate = identifier.process(half + N, u[half + N:half + 2 * N], y[half + N:half + 2 * N], FS)
    assert identifier.counters.gaps == 1 and identifier.counters.out_of_order == 0
    assert estimate is not None and estimate.level == "warn" and "gap of 100 samples" in estimate.message
    final = run_frames(identifier, u[half + 2 * N:], y[half + 2 * N:], k_start=half + 2 * N)
    assert final is not None and final.level == "ok"
    assert final.values[3] == pytest.approx(F0_TABLE_5_1, rel=0.01)  # as in the run without the gap
    # a frame from the past (a bag played again): counted as out of order
    back = identifier.process(0, u[:N], y[:N], FS)
    assert identifier.counters.out_of_order == 1 and back is not None and "expected" in back.message


def test_nonfinite_samples_are_dropped_and_other_rates_rejected() -> None:
    _, u, y = stage_record()
    identifier = FrameIdentifier(IdentifierConfig(method="ekf"))
    run_frames(identifier, u[:1000], y[:1000])
    y_bad = y[1000:1100].copy()
    y_bad[[10, 11, 50]] = [np.nan, np.inf, np.nan]
    estimate = identifier.process(1000, u[1000:1100], y_bad, FS)
    assert identifier.counters.nonfinite_samples == 3
    assert estimate is not None and all(math.isfinite(v) for v in estimate.values)
    assert "3 non-finite samples dropped" in estimate.message and estimate.sample == 1099
    assert identifier.process(1100, u[1100:1200], y[1100:1200], 2 * FS) is None
    assert identifier.counters.rejected_frames == 1 and "sample_rate_hz 20000" in identifier.last_rejection
    assert identifier.process(1100, u[1100:1200], y[1100:1150], FS) is None  # u, y of unequal length
    assert identifier.counters.rejected_frames == 2


def test_method_switch_restarts_from_theta0_and_tuning_change_keeps_state() -> None:
    _, u, y = stage_record()
    identifier = FrameIdentifier(IdentifierConfig(method="rls"))
    run_frames(identifier, u[:2000], y[:2000])
    assert identifier.law is not None
    theta = identifier.law.theta
    identifier.reconfigure(IdentifierConfig(method="rls", rls_forgetting_factor=0.5))
    np.testing.assert_array_equal(identifier.law.theta, theta)
    assert identifier.law.params.forgetting_factor == 0.5
    identifier.reconfigure(IdentifierConfig(method="ekf"))
    assert type(identifier.law).__name__ == "ContinuousEKF"
    np.testing.assert_allclose(identifier.law.theta, IdentifierConfig().theta0)
    assert identifier.counters.law_restarts == 1
    with pytest.raises(ValueError, match="method must be one of"):
        IdentifierConfig(method="lms").validated()
    with pytest.raises(ValueError, match="covariance_bound"):
        IdentifierConfig(rls_covariance_bound=1.0).validated()


def test_derived_variances_follow_first_order_propagation() -> None:
    theta = np.array([0.808, 77.6, 7.06e6])
    cov = np.array([[1e-4, 0.0, 2e-1], [0.0, 4.0, 0.0], [2e-1, 0.0, 1e6]])
    values, variances = derived_with_variance(theta, cov)

    def derived(th: np.ndarray) -> np.ndarray:
        return np.array([np.sqrt(th[2]) / (2 * np.pi), th[1] / (2 * np.sqrt(th[2])), th[0] / th[2]])

    step = theta * 1e-6
    jac = np.column_stack([(derived(theta + np.eye(3)[i] * step[i]) - derived(theta - np.eye(3)[i] * step[i]))
                           / (2 * step[i]) for i in range(3)])
    np.testing.assert_allclose(values[3:], derived(theta), rtol=1e-12)
    # central differences are exact to O(step²) ≈ 1e-12 relative here
    np.testing.assert_allclose(variances[3:], np.diag(jac @ cov @ jac.T), rtol=1e-6)
    # an undefined (inf) b0 variance leaves f0 and zeta defined
    _, partial = derived_with_variance(theta, [np.inf, 4.0, 1e6])
    assert math.isfinite(partial[3]) and math.isfinite(partial[4]) and math.isinf(partial[5])


@pytest.mark.ros
def test_node_identifies_the_table_5_1_stage_live_and_matches_the_offline_cli(ros_session, tmp_path) -> None:
    node = ros_session.start_node("nanopos_ident", "identifier", "-p", "method:=hekf", "-p", "excitation:=prbs")
    bag = tmp_path / "run"
    recorder = ros_session.start([sys.executable, "-m", "nanopos_tools.cli.main", "bag", "record", "/x/measurement",
                                  "-o", str(bag)], name="recorder")
    assert node.wait_for_output("identifier ready", 20), node.output()
    assert recorder.wait_for_output("recording to", 20), recorder.output()
    saved = tmp_path / "published.npz"
    source = ros_session.start([sys.executable, SOURCE, "--seconds", "2.5", "--subscribers", "2",
                                "--save", str(saved)], name="source")
    assert source.wait_for_output('"published"', 45), source.output()
    summary = json.loads(source.output().strip().splitlines()[-1])
    final = summary["final"]
    assert final is not None, source.output() + node.output()
    assert final["sample"] == summary["last_sample"] == 24999
    assert summary["estimates"] == summary["published"] == 250  # one per frame, none lost
    values = dict(zip(final["names"], final["values"], strict=True))
    assert final["units"][:4] == ["m/(s^2 V)", "1/s", "1/s^2", "Hz"]
    # one-mode stage at Table 5.1: 1 % on f0 covers the PRBS realisation (offline: within 0.1 %)
    assert values["f0_hz"] == pytest.approx(F0_TABLE_5_1, rel=0.01), final
    assert final["status"] == 0, final["status_message"]
    assert len(final["covariance_diagonal"]) == 6 and all(v >= 0 for v in final["covariance_diagonal"])

    # the same samples through identify() give the same θ: the node ran the offline kernels frame by frame
    data = np.load(saved)
    offline = identify(data["first_sample"] / FS, data["applied_voltage"], data["displacement"], method="hekf",
                       input_point="actuator", excitation="prbs", sample_rate_hz=FS)
    np.testing.assert_allclose(final["values"][:3], offline.final.theta, rtol=1e-9)

    # ... and `nanopos ident` on the recorded bag says the same
    recorder.signal(signal.SIGINT)
    assert recorder.process.wait(timeout=20) == 0, recorder.output()
    result = ros_session.nanopos("ident", str(bag), "--method", "hekf", "--excitation", "prbs", "--json", check=True)
    document = json.loads(result.stdout)
    assert document["samples"] == 25000
    np.testing.assert_allclose([document["final"][n]["value"] for n in ("b0", "a1", "a0")], final["values"][:3],
                               rtol=1e-9)

    # parameters: a bad method is refused with the reason, a switch is accepted
    bad = ros_session.nanopos("param", "set", "/identifier", "method", "lms")
    assert bad.returncode == 1 and "method must be one of" in bad.stderr
    good = ros_session.nanopos("param", "set", "/identifier", "method", "ekf")
    assert good.returncode == 0, good.stderr


@pytest.mark.ros
def test_identifier_composes_into_the_loop_container(ros_session) -> None:
    loop = ros_session.start_node("nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, identifier]",
                                  "-p", "preset:=table_5_1_payload", "-p", "sample_rate_hz:=10000.0",
                                  "-p", "real_time_factor:=1.0")
    assert loop.wait_for_output("composed loop running", 30), loop.output()
    echo = ros_session.nanopos("topic", "echo", "/x/estimates", "--once", "--timeout", "10", check=True)
    assert "names:" in echo.stdout and "f0_hz" in echo.stdout and "method: rls" in echo.stdout
