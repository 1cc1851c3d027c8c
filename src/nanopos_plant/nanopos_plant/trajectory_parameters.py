"""The trajectory node's kernel side without ROS (issue 22 item 3): the Trajectory kernel its
parameter values describe (`build_trajectory`, kinds in KINDS; the kernels are
nanopos_plant.models.trajectories) and `TrajectoryPort`, the trajectory the loop holds, which
swaps kernels on a parameter change and replaces non-finite samples. The node
(nanopos_plant.nodes.trajectory_node) declares the parameters and publishes the frames.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from nanopos_plant.models.trajectories import (
    BandLimitedNoise,
    FilteredPRBS,
    FilteredSteps,
    Frame,
    ModifiedTriangle,
    Ramp,
    Sinusoid,
    Trajectory,
)
from nanopos_plant.parameter_spec import ParameterSpec

KINDS = ("modified_triangle", "sinusoid", "filtered_prbs", "filtered_steps", "band_limited_noise", "ramp",
         "constant")


def build_trajectory(values: Mapping[str, Any]) -> Trajectory:
    """The Trajectory kernel the parameter values describe (raises ValueError with the reason)."""
    fs = float(values["sample_rate_hz"])
    kind = values["trajectory"]
    amp, offset = float(values["amplitude_m"]), float(values["offset_m"])
    cutoff = float(values["filter_cutoff_hz"]) or None
    if kind == "modified_triangle":
        return ModifiedTriangle(amp, float(values["frequency_hz"]), fs, float(values["linear_fraction"]),
                                int(values["derivatives"]), offset)
    if kind == "sinusoid":
        return Sinusoid(amp, float(values["frequency_hz"]), fs, float(values["phase_rad"]), offset)
    if kind == "filtered_prbs":
        return FilteredPRBS(amp, float(values["bit_rate_hz"]), int(values["n_bits"]), fs, cutoff,
                            int(values["filter_order"]), offset=offset)
    if kind == "filtered_steps":
        if cutoff is None:
            raise ValueError("filtered_steps needs filter_cutoff_hz > 0")
        return FilteredSteps([float(v) + offset for v in values["levels_m"]], float(values["dwell_s"]), fs,
                             cutoff, int(values["filter_order"]))
    if kind == "band_limited_noise":
        return BandLimitedNoise(float(values["rms_m"]), float(values["bandwidth_hz"]), fs, int(values["seed"]))
    if kind == "ramp":
        return Ramp(offset, offset + amp, float(values["ramp_duration_s"]), fs)
    if kind == "constant":
        return Sinusoid(0.0, 0.0, fs, 0.0, offset)
    raise ValueError(f"trajectory must be one of {', '.join(KINDS)}, got {kind!r}")


class TrajectoryPort(Trajectory):
    """The trajectory the loop holds: delegates to the node's current kernel, so a parameter
    change swaps the kernel without rebuilding the loop.

    Non-finite samples are replaced by the last finite one (r, ṙ, r̈ together) and counted in
    `rejected_samples`; each callback of `on_reject(reason, count)` hears of them."""

    def __init__(self, kernel: Trajectory) -> None:
        self.kernel = kernel
        self.sample_rate_hz = kernel.sample_rate_hz
        self.rejected_samples = 0
        self.on_reject: list[Callable[[str, int], None]] = []
        self._last = (0.0, 0.0, 0.0)

    def frame(self, k0: int, n: int) -> Frame:
        r, v, a = self.kernel.frame(k0, n)
        finite = np.isfinite(r) & np.isfinite(v) & np.isfinite(a)
        if not finite.all():
            r, v, a = (np.array(x, dtype=np.float64, copy=True) for x in (r, v, a))
            bad = np.flatnonzero(~finite)
            last = self._last
            for i in range(len(r)):
                if finite[i]:
                    last = (float(r[i]), float(v[i]), float(a[i]))
                else:
                    r[i], v[i], a[i] = last
            self.rejected_samples += len(bad)
            reason = f"non-finite reference at sample {k0 + int(bad[0])} ({len(bad)} in the frame)"
            for callback in self.on_reject:
                callback(reason, len(bad))
        if len(r):
            self._last = (float(r[-1]), float(v[-1]), float(a[-1]))
        return r, v, a


def trajectory_specs() -> list[ParameterSpec]:
    """The trajectory node's parameters (ROS-free: the node declares them, the tools check names)."""
    return [
        ParameterSpec("axis", "x", "axis namespace of the topics", read_only=True, true_text="y"),
        ParameterSpec("sample_rate_hz", 100e3, "loop sample rate fs (must equal the stage's)", "Hz", 1.0, 10e6,
                      read_only=True),
        ParameterSpec("frame_size", 100, "samples per frame N (must equal the stage's)", "samples", 1, 100000,
                      read_only=True),
        ParameterSpec("lead_frames", 10, "distributed mode: frames published ahead of the stage's clock",
                      "frames", 1, 50),
        ParameterSpec("trajectory", "modified_triangle", "reference signal", choices=KINDS),
        ParameterSpec("amplitude_m", 1e-6, "amplitude (triangle alpha, sinusoid A, PRBS level, ramp rise)",
                      "m", 0.0, 1e-3),
        ParameterSpec("frequency_hz", 80.0, "fundamental frequency (triangle 1/tau_p, sinusoid f)", "Hz",
                      0.0, 1e6),
        ParameterSpec("linear_fraction", 0.9, "modified triangle: linear fraction h (§2.11)", "-", 0.0, 1.0),
        ParameterSpec("derivatives", 2, "modified triangle: continuous derivatives n_d (§2.11)", "", 1, 6),
        ParameterSpec("offset_m", 0.0, "offset added to r", "m", -1e-3, 1e-3),
        ParameterSpec("phase_rad", 0.0, "sinusoid phase", "rad", -10.0, 10.0),
        ParameterSpec("bit_rate_hz", 40.0, "filtered PRBS bit rate (§2.4.1: 40 Hz)", "Hz", 1e-3, 1e7),
        ParameterSpec("n_bits", 5, "filtered PRBS register length (§2.4.1: 5 bits)", "", 2, 20),
        ParameterSpec("filter_cutoff_hz", 10.0, "Butterworth cut-off of the PRBS/steps (§2.4.1: 10 Hz); "
                      "0 = unfiltered", "Hz", 0.0, 5e6),
        ParameterSpec("filter_order", 2, "Butterworth order of the PRBS/steps filter", "", 1, 8),
        ParameterSpec("levels_m", [0.0, 1e-6], "filtered steps: the levels", "m", -1e-3, 1e-3),
        ParameterSpec("dwell_s", 0.01, "filtered steps: time at each level", "s", 1e-9, 1e6),
        ParameterSpec("rms_m", 1e-7, "band-limited noise: rms", "m", 0.0, 1e-3),
        ParameterSpec("bandwidth_hz", 1e3, "band-limited noise: bandwidth", "Hz", 1e-3, 5e6),
        ParameterSpec("seed", 0, "band-limited noise: seed", "", 0, 2**31 - 1),
        ParameterSpec("ramp_duration_s", 0.01, "ramp: rise time from offset to offset + amplitude", "s",
                      1e-9, 1e6),
    ]
