"""The law as the loop steps it, without ROS (issue 22 item 3).

`LawPort` binds `step`/`reset` to the current law object (a parameter change rebinds it at a frame
boundary); `nanopos_plant.loop.ClosedLoop` (composed) and the controller node's lockstep
(distributed) both step a port. `DisturbanceRecordingPort` is the hysteresis compensator's port:
it also records the compensator's estimate of the input disturbance d̂_u of every sample (2.34).
Both offer `compiled_form(samples)` (nanopos_plant.compiled): the bound law's form, the recording
port's with the d̂_u trace, so a compiled loop can step a port as it steps a law.
"""
from __future__ import annotations

import math
from typing import Any

from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation, recorded_disturbance
from nanopos_plant.compiled import CompiledForm, compiled_form


class LawPort:
    """The law as the loop kernel sees it: `step`/`reset` bound to the current law object."""

    def __init__(self, law: Any) -> None:
        self.bind(law)

    def bind(self, law: Any) -> None:
        self.law = law
        self.step = law.step
        self.reset = law.reset
        self.sample_rate_hz = float(law.sample_rate_hz)
        self.measurement_channels = tuple(getattr(law, "measurement_channels", ("displacement",)))

    def compiled_form(self, samples: int) -> CompiledForm | None:
        """The compiled form of the law bound now (None when that law has none): read through
        `self.law` at each call, so a `bind()` to another law is followed at the next frame."""
        return compiled_form(self.law, samples)


class DisturbanceRecordingPort(LawPort):
    """A `HysteresisCompensation` law as the loop steps it, recording d̂_u = η̂/K̂ − u_h of every
    sample (2.34) in `disturbance` (NaN while `compensate` is off: the observer does not run)."""

    def __init__(self, law: Any) -> None:
        self.disturbance: list[float] = []
        super().__init__(law)

    def bind(self, law: Any) -> None:
        super().bind(law)
        self.step = self.step_recording

    def step_recording(self, reference: Any, measurement: Any) -> float:
        law = self.law
        u = law.step(reference, measurement)
        if law.params.compensate:
            est = law.estimates()
            self.disturbance.append((est["c"] * u + est["eta_h"]) / est["gain"] - u)  # η̂/K̂ − u (2.34)
        else:
            self.disturbance.append(math.nan)
        return float(u)

    def compiled_form(self, samples: int) -> CompiledForm | None:
        """The bound law's compiled form with a d̂_u trace of `samples` slots; `store()` hands the
        law its state back and appends the trace to `disturbance`, as `step_recording` would have.
        None for a law other than `HysteresisCompensation` (only its layout is known to the trace)."""
        law = self.law
        if not isinstance(law, HysteresisCompensation):
            return None
        form = law.compiled_form(samples, record_disturbance=True)
        if form is None:
            return None
        store_law = form.store

        def store() -> None:
            if store_law is not None:
                store_law()
            self.disturbance.extend(recorded_disturbance(form).tolist())

        form.store = store
        return form
