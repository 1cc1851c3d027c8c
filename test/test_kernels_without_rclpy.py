"""The ROS-free pieces that used to sit in node modules import and work without ROS (issue 22 item 3):
parameter specs and their checks, the stage's parameter table, the controllers' law binding and law
ports, the creep compensator's and MRAC's settings, the identifier's frame core and its config, the
one propagation of the derived estimates' variances, and the trajectory node's kernel side.

Each module is imported and used in a fresh interpreter in which importing rclpy, rcl_interfaces or
any ROS message package (`*_msgs`, `nanopos_msgs`) fails, so a module that pulls one in (directly or
through another module) fails here whatever the test process itself has loaded; each snippet then
checks what the module does, so an import that succeeds on an emptied module would still fail.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

_BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in ("rclpy", "rcl_interfaces") or top.endswith("_msgs"):
            raise ImportError(f"{name} is blocked: a kernel must not import ROS")
        return None
sys.meta_path.insert(0, Block())
"""
_AFTER = """
print(sorted({m.split(".")[0] for m in sys.modules if m.split(".")[0] in ("rclpy", "rcl_interfaces")
              or m.split(".")[0].endswith("_msgs")}))
"""

# module -> a snippet that uses it (asserts on what it computes); run after the blocker
USES = {
    "nanopos_plant.parameter_spec": """
        from nanopos_plant.parameter_spec import DEFAULT_MAX_LENGTH, ParameterSpec, check_value
        spec = ParameterSpec("gain", 1.0, "a gain", "V", 0.0, 2.0)
        check_value(spec, 1.5)
        try:
            check_value(spec, 3.0)
        except ValueError as e:
            assert "above its maximum 2 V" in str(e), e
        else:
            raise AssertionError("3.0 above the maximum 2.0 was accepted")
        assert ParameterSpec("xs", [0.1], "list", "m", 0.0, 1.0).constraints_text() == (
            f"unit: m; length: 1..{DEFAULT_MAX_LENGTH}; elements: 0..1")
    """,
    "nanopos_plant.nodes.stage_specs": """
        from nanopos_plant.models.presets import get_preset
        from nanopos_plant.nodes.stage_specs import base_specs, preset_specs
        from nanopos_plant.parameter_spec import check_value
        specs = base_specs() + preset_specs(get_preset("table_3_1"))
        names = [s.name for s in specs]
        assert "axis" in names and "preset" in names and len(names) == len(set(names)), names
        for s in specs:
            check_value(s, s.default)  # every stated default passes its own checks
    """,
    "nanopos_plant.trajectory_parameters": """
        import math
        import numpy as np
        from nanopos_plant.models.trajectories import Trajectory
        from nanopos_plant.trajectory_parameters import TrajectoryPort, build_trajectory, trajectory_specs
        specs = {spec.name: spec for spec in trajectory_specs()}
        assert specs["trajectory"].default == "modified_triangle" and "sinusoid" in specs["trajectory"].choices
        values = {"sample_rate_hz": 1e4, "trajectory": "sinusoid", "amplitude_m": 1e-6, "offset_m": 0.0,
                  "filter_cutoff_hz": 0.0, "frequency_hz": 100.0, "phase_rad": 0.0}
        r, _, _ = build_trajectory(values).frame(0, 100)
        assert abs(float(np.max(r)) - 1e-6) < 1e-9  # one period at 100 samples: the peak within 0.1 %
        try:
            build_trajectory({**values, "trajectory": "spiral"})
        except ValueError as e:
            assert "trajectory must be one of" in str(e), e
        else:
            raise AssertionError("an unknown trajectory kind was accepted")

        class Broken(Trajectory):
            sample_rate_hz = 1e4
            def frame(self, k0, n):
                r = np.arange(k0, k0 + n, dtype=float)
                r[2] = math.nan
                return r, np.zeros(n), np.zeros(n)

        port, heard = TrajectoryPort(Broken()), []
        port.on_reject.append(lambda reason, count: heard.append((reason, count)))
        r, _, _ = port.frame(0, 4)
        assert list(r) == [0.0, 1.0, 1.0, 3.0] and port.rejected_samples == 1, (r, port.rejected_samples)
        assert heard == [("non-finite reference at sample 2 (1 in the frame)", 1)], heard
    """,
    "nanopos_control.law_binding": """
        from nanopos_control.law_binding import LawBinding, base_specs, law_specs, positive
        from nanopos_control.laws.integral import Integral, IntegralParams
        from nanopos_plant.models.presets import get_preset
        binding = LawBinding(Integral, IntegralParams,
                             {"integral_gain": positive("k_i (§3.4.1)", "V/(m s)", 1e15)},
                             defaults=lambda preset: IntegralParams(123.0))
        assert [s.name for s in base_specs(binding)][:2] == ["axis", "plant_preset"]
        specs = {s.name: s for s in law_specs(binding, get_preset("table_3_1"))}
        assert specs["integral_gain"].default == 123.0 and specs["integral_gain"].unit == "V/(m s)"
        assert specs["sample_rate_hz"].default == get_preset("table_3_1").sample_rate_hz
    """,
    "nanopos_control.law_ports": """
        import math
        from nanopos_control.law_ports import DisturbanceRecordingPort, LawPort
        from nanopos_control.laws.hysteresis_compensation import (HysteresisCompensation,
                                                                  HysteresisCompensationParams)
        from nanopos_control.laws.integral import Integral, IntegralParams
        from nanopos_plant.models.hysteresis import table_2_1_params
        from nanopos_plant.models.samples import ReferenceSample, StageSample
        r, y = ReferenceSample(1e-6), StageSample(0.0)
        port, twin = LawPort(Integral(IntegralParams(1e3), 1e4)), Integral(IntegralParams(1e3), 1e4)
        assert [port.step(r, y) for _ in range(3)] == [twin.step(r, y) for _ in range(3)]
        assert port.measurement_channels == ("displacement",) and port.sample_rate_hz == 1e4
        params = HysteresisCompensationParams.from_hysteresis(table_2_1_params("5um_5hz"))
        recording = DisturbanceRecordingPort(HysteresisCompensation(params, 5e4))
        for _ in range(3):
            recording.step(r, y)
        assert len(recording.disturbance) == 3 and all(math.isfinite(d) for d in recording.disturbance)
    """,
    "nanopos_control.laws.creep_settings": """
        from nanopos_control.laws.creep_settings import CreepCompensatorSettings, creep_compensator_defaults
        from nanopos_plant.models.presets import get_preset
        preset = get_preset("table_2_1")
        settings = creep_compensator_defaults(preset)
        assert settings.linear_gain == float(preset.model.dc_gain())
        assert settings.law_params().linear_gain == settings.linear_gain
        try:
            CreepCompensatorSettings(1e-7, (0.05, 0.1), (1.0,)).law_params()
        except ValueError as e:
            assert "each creep element needs both (C.4)" in str(e), e
        else:
            raise AssertionError("2 fractions with 1 time constant were accepted")
    """,
    "nanopos_ident.laws.mrac_settings": """
        import math
        from nanopos_ident.laws.mrac import ModelReferenceAdaptiveControl
        from nanopos_ident.laws.mrac_settings import TrackingPort, TrackingTally, initial_theta, mrac_defaults
        from nanopos_plant.models.presets import get_preset
        from nanopos_plant.models.samples import ReferenceSample, StageSample
        preset = get_preset("table_6_1_payload")
        settings = mrac_defaults(preset)
        assert settings.theta0 == initial_theta(preset)
        assert all(lo <= t <= hi for lo, t, hi in zip(settings.bounds_lower, settings.theta0, settings.bounds_upper))
        tally = TrackingTally()
        port = TrackingPort(ModelReferenceAdaptiveControl(settings.mrac_params(), preset.sample_rate_hz), tally)
        port.step(ReferenceSample(2e-6), StageSample(1e-6))
        port.step(ReferenceSample(-1e-6), StageSample(0.0))
        assert tally.samples == 2 and tally.reference_max_m == 2e-6
        assert math.isclose(tally.sum_sq, 2e-12, rel_tol=1e-9)  # (1 µm)² twice, to rounding
    """,
    "nanopos_ident.laws.regressor": """
        import math
        from nanopos_ident.laws.regressor import derived_parameters, derived_with_variance
        theta = (0.808, 77.6, 7.06e6)
        values, variances = derived_with_variance(theta, [1e-4, 4.0, 1e6])
        derived = derived_parameters(theta)
        assert values[3:] == [derived["f0_hz"], derived["damping"], derived["dc_gain"]]
        assert variances[:3] == [1e-4, 4.0, 1e6] and all(v > 0 for v in variances[3:])
        assert all(math.isnan(v) for v in derived_with_variance((1.0, 1.0, 0.0), [1.0, 1.0, 1.0])[1][3:])
    """,
    "nanopos_ident.frame_identifier": """
        import dataclasses
        from nanopos_ident.frame_identifier import IdentifierConfig, config_from_values
        config = IdentifierConfig()
        values = {f.name: getattr(config, f.name) for f in dataclasses.fields(IdentifierConfig)}
        values = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}  # as ROS hands them
        assert config_from_values(values) == config
        try:
            config_from_values({**values, "method": "magic"})
        except ValueError as e:
            assert "method" in str(e), e
        else:
            raise AssertionError("an unknown method was accepted")
    """,
}


def _run_without_ros(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _BLOCKER + code + _AFTER], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("module", sorted(USES))
def test_the_module_imports_and_works_without_ros(module: str) -> None:
    done = _run_without_ros(f"import {module}\n" + textwrap.dedent(USES[module]))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout


@pytest.mark.parametrize("node_module", ["nanopos_control.nodes.controller", "nanopos_ident.nodes.identifier_node",
                                         "nanopos_plant.nodes.trajectory_node"])
def test_the_blocker_does_block_ros(node_module: str) -> None:
    """The node modules need rclpy: with the blocker they must fail (else the tests above prove nothing)."""
    pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")
    done = _run_without_ros(f"import {node_module}\n")
    assert done.returncode != 0 and "is blocked: a kernel must not import ROS" in done.stderr, done.stderr


def test_the_node_modules_still_offer_the_moved_names() -> None:
    """Old imports keep working: the node modules re-export what moved out of them."""
    pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")
    from nanopos_control import law_binding, law_ports
    from nanopos_control.laws import creep_settings
    from nanopos_control.nodes import controller, creep_compensator_node
    from nanopos_ident import frame_identifier
    from nanopos_ident.laws import mrac_settings
    from nanopos_ident.nodes import identifier_node, mrac_controller_node
    from nanopos_plant import parameter_spec, trajectory_parameters
    from nanopos_plant.nodes import common, trajectory_node

    assert trajectory_node.trajectory_specs is trajectory_parameters.trajectory_specs

    assert common.ParameterSpec is parameter_spec.ParameterSpec
    assert common.check_value is parameter_spec.check_value
    assert controller.LawBinding is law_binding.LawBinding and controller.LawPort is law_ports.LawPort
    assert creep_compensator_node.CreepCompensatorSettings is creep_settings.CreepCompensatorSettings
    assert mrac_controller_node.TrackingPort is mrac_settings.TrackingPort
    assert identifier_node.config_from_values is frame_identifier.config_from_values
    assert trajectory_node.build_trajectory is trajectory_parameters.build_trajectory
    assert trajectory_node.TrajectoryPort is trajectory_parameters.TrajectoryPort


def test_the_descriptor_is_built_on_the_ros_side_as_before() -> None:
    """`spec.descriptor()` (kept for callers) is `nodes.common.parameter_descriptor(spec)`."""
    pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")
    from nanopos_plant.nodes.common import ParameterSpec, parameter_descriptor

    spec = ParameterSpec("creep_fractions", [0.05], "creep", "-", 0.0, 10.0, max_length=16)
    assert spec.descriptor() == parameter_descriptor(spec)
    d = parameter_descriptor(ParameterSpec("preset", "a", "stage", choices=("a", "b"), or_stage_file=True))
    assert d.description == "stage (one of: a, b, or a stage YAML file)"
    assert d.additional_constraints == "one of: a, b; or the path of a stage YAML file (.yaml/.yml)"
