"""Repetitive control around its inner law, as the RC node runs it (thesis §4.3.1 (4.5)–(4.10); no ROS).

`RepetitiveSettings` are the RC block's parameters as the node (nanopos_control.nodes.
rc_controller_node) names them, `RepetitiveLoopParams` those with the inner law's (PI §4.3.2 or DI
(3.44)), and `RepetitiveLoop` the kernel `RepetitiveControl` (nanopos_control.laws.repetitive)
around that inner law, with live parameter changes (a new period re-sizes the delay line (4.6)).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from nanopos_control.laws.damping_integral import DampingIntegral
from nanopos_control.laws.proportional_integral import ProportionalIntegral, ProportionalIntegralParams
from nanopos_control.laws.repetitive import RepetitiveControl, RepetitiveParams
from nanopos_plant.compiled import CompiledForm
from nanopos_plant.models.samples import ReferenceSample, StageSample

TABLE_4_4_TAU_DELTA_25HZ = 3.07709e-4  # τ_δ, s, Table 4.4 at f_p = 25 Hz (thesis tuning, an input)


@dataclass(frozen=True)
class RepetitiveSettings:
    """The RC block's parameters as the node names them (reference_period_s is RepetitiveParams.period_s)."""

    reference_period_s: float = 0.04  # τ_p, s (4.5): 25 Hz, the first RC rows of Table 4.5
    delay_advance_s: float = TABLE_4_4_TAU_DELTA_25HZ  # τ_δ (Table 4.4)
    q_order: int = 6  # §4.4.2
    q_cutoff_hz: float = 2000.0  # Table 4.3
    wt_order: int = 6  # §4.4.2
    wt_cutoff_hz: float = 580.0  # Table 4.3
    wt_gain: float = 0.45  # k_T, Table 4.3
    max_period_s: float = 0.05  # delay buffer, s (structural)
    delay_filter: str = "lagrange"
    delay_filter_order: int = 3

    def repetitive_params(self) -> RepetitiveParams:
        """The kernel's params (validated), with a reason that names reference_period_s."""
        if math.isfinite(self.reference_period_s) and self.reference_period_s > self.max_period_s:
            raise ValueError(
                f"reference_period_s {self.reference_period_s:g} s exceeds max_period_s {self.max_period_s:g} s: "
                f"the delay line cannot hold one period (max_period_s is read-only: restart the node with a "
                f"larger one)")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "reference_period_s"}
        return RepetitiveParams(period_s=self.reference_period_s, **fields).validated()


@dataclass(frozen=True)
class RepetitiveLoopParams:
    """Parameters of the RC block and of its inner law."""

    repetitive: RepetitiveParams
    inner: Any  # ProportionalIntegralParams | DampingIntegralParams


class RepetitiveLoop:
    """RepetitiveControl around its inner law, with the node's combined params.

    `set_params` applies a new period through `RepetitiveControl.set_period` (the delay line keeps
    its history) and the other RC parameters through `set_params`; the inner law's new gains are
    applied in place (state kept) and the RC block re-reads its reference prefilter.
    `compiled_form` is the RC block's (PI and DI inner laws both have one).
    """

    def __init__(self, params: RepetitiveLoopParams, sample_rate_hz: float) -> None:
        inner_type = ProportionalIntegral if isinstance(params.inner, ProportionalIntegralParams) else DampingIntegral
        self.inner: Any = inner_type(params.inner, sample_rate_hz)
        self.rc = RepetitiveControl(params.repetitive, sample_rate_hz, self.inner)
        self.sample_rate_hz = float(sample_rate_hz)
        self.measurement_channels = self.rc.measurement_channels
        self._params = params

    @property
    def params(self) -> RepetitiveLoopParams:
        return self._params

    def set_params(self, new: RepetitiveLoopParams) -> None:
        old = self._params
        if new.inner != old.inner:
            self.inner.set_params(new.inner)
            self.rc.refresh_inner()
        rc_old, rc_new = old.repetitive, new.repetitive
        if (rc_new.period_s, rc_new.delay_advance_s) != (rc_old.period_s, rc_old.delay_advance_s):
            self.rc.set_period(rc_new.period_s, rc_new.delay_advance_s)  # re-sizes the delay line (4.6)
        if rc_new != self.rc.params:
            self.rc.set_params(rc_new)
        self._params = new

    def stage_requirements(self) -> dict[str, Any]:
        return self.rc.stage_requirements()

    def reset(self) -> None:
        self.rc.reset()

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        return self.rc.step(reference, measurement)

    def compiled_form(self, samples: int) -> CompiledForm | None:
        """That of its RepetitiveControl (state stored back into it and into the inner law)."""
        return self.rc.compiled_form(samples)

    @property
    def delay_samples(self) -> float:
        return self.rc.delay_samples
