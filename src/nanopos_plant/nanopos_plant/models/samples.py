"""The per-sample values that pass between kernels in the loop (SI units).

These are the Python faces of one sample of the DDS frames (nanopos_msgs): the loop executor
builds them from the stage and trajectory kernels and hands them to feed-forward and feedback
laws. They are immutable so a law cannot change what another law sees.
"""
from __future__ import annotations

from dataclasses import dataclass

MEASUREMENT_CHANNELS = (
    "displacement",
    "force_voltage",
    "charge",
    "shunt_voltage",
    "applied_voltage",
    "true_displacement",
)


@dataclass(frozen=True, slots=True)
class ReferenceSample:
    """Reference r_k and its derivatives at t_k = k / fs."""

    position: float  # r, m
    velocity: float = 0.0  # dr/dt, m/s
    acceleration: float = 0.0  # d²r/dt², m/s²


@dataclass(frozen=True, slots=True)
class StageSample:
    """What the stage's instrumentation reports at t_k (step 1 of the sample cycle)."""

    displacement: float  # y_m: ADC reading of the anti-aliased capacitive sensor, scaled to m
    force_voltage: float = 0.0  # v_f of the piezoelectric force transducer, V (3.4)
    charge: float = 0.0  # q on the actuator electrodes, C (3.3)
    shunt_voltage: float = 0.0  # voltage across the series shunt Z(s) = sL + R, V (fig. 3.10)
    applied_voltage: float = 0.0  # u_a at the actuator after the amplifier, V
    true_displacement: float = 0.0  # w, m: simulation truth, never used by a control law

    def channel(self, name: str) -> float:
        """The value of measurement channel `name` (one of MEASUREMENT_CHANNELS)."""
        return float(getattr(self, name))
