"""The MRAC node's ROS-free pieces (Chapter 6; the law is nanopos_ident.laws.mrac): its parameters
as the node names them (MracSettings -> MracParams), its defaults and the initial estimate θ_p(0)
(6.1) of a preset, and the tracking-error tally of its status with the port that counts it. The
variances of the derived estimates are `nanopos_ident.laws.regressor.derived_with_variance`."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from nanopos_control.law_ports import LawPort
from nanopos_ident.laws.mrac import MracParams, default_bounds
from nanopos_ident.laws.projection import ParameterBounds
from nanopos_ident.laws.regressor import theta_from_model
from nanopos_plant.models.presets import StagePreset, get_preset, preset_names

THETA_UNITS = "[m/(s^2 V), 1/s, 1/s^2]"


@dataclass(frozen=True)
class MracSettings:
    """MracParams as ROS parameters (flat; the bounds as two lists; 0 switches the rate guard off)."""

    theta0: tuple[float, float, float]
    bounds_lower: tuple[float, float, float]
    bounds_upper: tuple[float, float, float]
    filter_cutoff_hz: float = 1100.0  # Table 6.2
    reference_model_cutoff_hz: float = 900.0  # Table 6.2
    observer_cutoff_hz: float = 900.0  # Table 6.2
    reference_frequency_hz: float = 50.0  # (6.6), §6.5.2
    adaptive_gain_thesis: tuple[float, float, float] = (5e6, 5e1, 5e7)  # §6.4.2
    forgetting_factor: float = 2.0  # §6.4.2
    alpha0: float = 1e-3  # §6.4.2
    prefilter_order: int = 3
    band2_gain: float = 0.01  # (6.6)
    adaptive: bool = True
    controller_update_samples: int = 40
    command_limit_v: float = 1e3
    max_estimate_rate: float = 0.0  # 1/s; 0 = off (MracParams: inf)

    def mrac_params(self) -> MracParams:
        """The kernel's params (validated: ValueError names the field and the equation)."""
        for name in ("theta0", "bounds_lower", "bounds_upper", "adaptive_gain_thesis"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"{name} must hold 3 values {THETA_UNITS} (b0, a1, a0) (6.1), got "
                                 f"{list(getattr(self, name))}")
        if self.max_estimate_rate < 0:
            raise ValueError(f"max_estimate_rate must be >= 0 1/s (0: off), got {self.max_estimate_rate}")
        bounds = ParameterBounds(tuple(float(v) for v in self.bounds_lower),  # type: ignore[arg-type]
                                 tuple(float(v) for v in self.bounds_upper)).validated()  # type: ignore[arg-type]
        theta0 = tuple(float(v) for v in self.theta0)
        if not all(lo <= t <= hi for lo, t, hi in zip(bounds.lower, theta0, bounds.upper, strict=True)):
            raise ValueError(f"theta0 {list(theta0)} lies outside the bounds [{list(bounds.lower)}, "
                             f"{list(bounds.upper)}] of the projection (D.5)")
        return MracParams(
            theta0=theta0,  # type: ignore[arg-type]
            filter_cutoff_hz=float(self.filter_cutoff_hz),
            reference_model_cutoff_hz=float(self.reference_model_cutoff_hz),
            observer_cutoff_hz=float(self.observer_cutoff_hz),
            reference_frequency_hz=float(self.reference_frequency_hz),
            adaptive_gain_thesis=tuple(float(v) for v in self.adaptive_gain_thesis),  # type: ignore[arg-type]
            forgetting_factor=float(self.forgetting_factor),
            alpha0=float(self.alpha0),
            prefilter_order=int(self.prefilter_order),
            band2_gain=float(self.band2_gain),
            bounds=bounds,
            adaptive=bool(self.adaptive),
            controller_update_samples=int(self.controller_update_samples),
            command_limit_v=float(self.command_limit_v),
            max_estimate_rate=float(self.max_estimate_rate) if self.max_estimate_rate > 0 else math.inf,
        ).validated()


def mrac_defaults(preset: StagePreset) -> MracSettings:
    """The MRAC node's defaults on `preset`: θ_p(0) (6.1) and the default projection box around it (D.5)."""
    theta0 = initial_theta(preset)
    box = default_bounds(theta0)
    return MracSettings(theta0=theta0, bounds_lower=tuple(float(v) for v in box.lower),  # type: ignore[arg-type]
                        bounds_upper=tuple(float(v) for v in box.upper))  # type: ignore[arg-type]


def initial_theta(preset: StagePreset) -> tuple[float, float, float]:
    """θ_p(0) (6.1): the first mode of the preset, of its no-payload twin for a `*_payload` preset (§6.5.2)."""
    name = preset.name
    if name.endswith("_payload") and not name.endswith("_no_payload"):
        twin = name[: -len("_payload")] + "_no_payload"
        if twin in preset_names():
            preset = get_preset(twin)
    mode = preset.model.modes[0]
    b0, a1, a0 = (float(v) for v in theta_from_model(mode.gain, mode.damping, mode.natural_frequency))
    return b0, a1, a0


@dataclass
class TrackingTally:
    """r − y over the samples of a frame (and the largest |r| of the run), counted per sample."""

    sum_sq: float = 0.0
    samples: int = 0
    nonfinite: int = 0
    reference_max_m: float = 0.0

    def frame_done(self) -> tuple[float, int, int]:
        """(RMS error of the frame, its samples, its non-finite errors), and a new frame begins."""
        rms = math.sqrt(self.sum_sq / self.samples) if self.samples else 0.0
        out = (rms, self.samples, self.nonfinite)
        self.sum_sq, self.samples, self.nonfinite = 0.0, 0, 0
        return out


class TrackingPort(LawPort):
    """The law's port, counting the tracking error of every sample it steps (the MRAC status)."""

    def __init__(self, law: Any, tally: TrackingTally) -> None:
        self.tally = tally
        super().__init__(law)

    def bind(self, law: Any) -> None:
        super().bind(law)
        inner, tally = law.step, self.tally

        def step(reference: Any, measurement: Any) -> float:
            u = inner(reference, measurement)
            r = reference.position
            e = r - measurement.displacement
            if math.isfinite(e):
                tally.sum_sq += e * e
                if abs(r) > tally.reference_max_m:
                    tally.reference_max_m = abs(r)
            else:
                tally.nonfinite += 1
            tally.samples += 1
            return float(u)

        self.step = step

    def compiled_form(self, samples: int) -> Any:
        """The compiled-form contract (nanopos_plant.compiled): the law's form with the tally counted
        in the step (LawPort's own would offer the bare law's form: compiled frames would count nothing)."""
        return self.tracking_compiled_form(samples)

    def tracking_compiled_form(self, samples: int) -> Any:
        """The law's compiled form with this port's tally counted in the same step
        (`mrac_tracking_step`); None when the law has none."""
        get = getattr(self.law, "compiled_form", None)
        return None if get is None else get(samples, tracking=self.tally)
