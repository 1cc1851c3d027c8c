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
