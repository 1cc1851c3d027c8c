"""Lumped-parameter modal model of a flexure-guided piezo stage, thesis §3.2.2–3.2.4.

The displacement w (m) of a point on the structure, driven by the actuator voltage u_a (V)
through the force f_a = e_a (u_a + d_u) (3.1), is the truncated modal sum

    G_w(s) = sum_i beta_i / (s^2 + 2 zeta_i omega_i s + omega_i^2) + D_r          (3.2)

with the induced charge G_q(s) = C_p (1 + alpha G_w(s)) (3.3) and the piezoelectric force
transducer voltage G_f(s) = k_s (G_w(s) - k_f) (3.4). The single-mode models of chapters 4–6
((4.3), (5.1), (6.1)) are the case n_w = 1, D_r = 0.

State convention (shared with the stage and the compiled loop): mode i contributes the pair
(x_i, xdot_i) with  xddot_i + 2 zeta_i omega_i xdot_i + omega_i^2 x_i = beta_i u_e,  so that the
physical displacement is w = sum_i x_i + D_r u_e and the velocity is sum_i xdot_i.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _finite(name: str, value: float, equation: str) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r} ({equation})")


@dataclass(frozen=True)
class Mode:
    """One vibration mode of (3.2)."""

    gain: float  # beta_i, m s^-2 V^-1  (3.2)
    damping: float  # zeta_i, dimensionless  (3.2)
    natural_frequency: float  # omega_i, rad/s  (3.2)

    def validated(self) -> Mode:
        """Return self, or raise ValueError naming the bad field."""
        _finite("gain", self.gain, "(3.2)")
        if not self.damping > 0 or not math.isfinite(self.damping):
            raise ValueError(f"damping must be > 0 and finite, got {self.damping!r} (3.2)")
        if not self.natural_frequency > 0 or not math.isfinite(self.natural_frequency):
            raise ValueError(
                f"natural_frequency must be > 0 rad/s and finite, got {self.natural_frequency!r} (3.2)"
            )
        return self

    @property
    def frequency_hz(self) -> float:
        """omega_i / 2 pi, Hz."""
        return self.natural_frequency / (2.0 * math.pi)

    @property
    def static_gain(self) -> float:
        """beta_i / omega_i^2, m/V: the mode's share of G_w(0)."""
        return self.gain / self.natural_frequency**2

    @classmethod
    def from_polynomial(cls, b0: float, a0: float, a1: float) -> Mode:
        """The mode b0 / (s^2 + a1 s + a0) of (5.1)/(6.1): beta = b0, omega = sqrt(a0), zeta = a1/2omega."""
        if not a0 > 0:
            raise ValueError(f"a0 must be > 0 1/s^2, got {a0!r} (5.1)")
        omega = math.sqrt(a0)  # (5.2): a0 = k/m = omega_0^2
        return cls(gain=b0, damping=a1 / (2.0 * omega), natural_frequency=omega).validated()


@dataclass(frozen=True)
class ChargeModel:
    """Charge on the actuator electrodes, q = C_p (u_a + alpha w) (3.3)."""

    capacitance: float  # C_p, F  (3.3)
    coupling: float  # alpha = e_a / C_p, V/m  (3.3)

    def validated(self) -> ChargeModel:
        """Return self, or raise ValueError naming the bad field."""
        if not self.capacitance > 0 or not math.isfinite(self.capacitance):
            raise ValueError(f"capacitance must be > 0 F and finite, got {self.capacitance!r} (3.3)")
        _finite("coupling", self.coupling, "(3.3)")
        return self


@dataclass(frozen=True)
class ForceSensorModel:
    """Piezoelectric force transducer, v_f = k_s (w - k_f u_a) (3.4)."""

    sensor_gain: float  # k_s, V/m  (3.4)
    feedthrough: float  # k_f = e_a / k_a, m/V  (3.4)

    def validated(self) -> ForceSensorModel:
        """Return self, or raise ValueError naming the bad field."""
        _finite("sensor_gain", self.sensor_gain, "(3.4)")
        if self.sensor_gain == 0:
            raise ValueError("sensor_gain must be non-zero V/m (3.4)")
        _finite("feedthrough", self.feedthrough, "(3.4)")
        return self


@dataclass(frozen=True)
class ModalModel:
    """G_w(s) of (3.2) with optional charge (3.3) and force-sensor (3.4) outputs."""

    modes: tuple[Mode, ...]
    residual: float = 0.0  # D_r, m/V  (3.2)
    charge: ChargeModel | None = None
    force: ForceSensorModel | None = None

    def __post_init__(self) -> None:
        # accept any sequence of modes but store a tuple, so the model stays hashable/frozen
        object.__setattr__(self, "modes", tuple(self.modes))

    def validated(self) -> ModalModel:
        """Return self, or raise ValueError naming the bad field."""
        if len(self.modes) == 0:
            raise ValueError("modes must hold at least one Mode (3.2): n_w >= 1")
        for i, mode in enumerate(self.modes):
            if not isinstance(mode, Mode):
                raise ValueError(f"modes[{i}] must be a Mode, got {type(mode).__name__} (3.2)")
            try:
                mode.validated()
            except ValueError as err:
                raise ValueError(f"modes[{i}].{err}") from None
        _finite("residual", self.residual, "(3.2)")
        if self.charge is not None:
            self.charge.validated()
        if self.force is not None:
            self.force.validated()
        return self

    # -- the modal state convention ---------------------------------------------------------
    @property
    def n_modes(self) -> int:
        """n_w of (3.2)."""
        return len(self.modes)

    @property
    def n_states(self) -> int:
        """Two states (x_i, xdot_i) per mode."""
        return 2 * len(self.modes)

    def state_matrices(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(A, B, C, D) from u_e = u_a + d_u to w, states (x_1, xdot_1, x_2, xdot_2, ...)."""
        n = self.n_states
        a = np.zeros((n, n))
        b = np.zeros((n, 1))
        for i, mode in enumerate(self.modes):
            j = 2 * i
            a[j, j + 1] = 1.0
            a[j + 1, j] = -mode.natural_frequency**2  # (3.2) denominator
            a[j + 1, j + 1] = -2.0 * mode.damping * mode.natural_frequency
            b[j + 1, 0] = mode.gain  # beta_i
        c = np.zeros((1, n))
        c[0, 0::2] = 1.0  # w = sum_i x_i
        d = np.array([[self.residual]])  # D_r
        return a, b, c, d

    def velocity_row(self) -> FloatArray:
        """Row vector giving dw/dt = sum_i xdot_i from the modal state (D_r du/dt excluded)."""
        row = np.zeros(self.n_states)
        row[1::2] = 1.0
        return row

    # -- transfer functions ------------------------------------------------------------------
    def state_space(self) -> control.StateSpace:
        """G_w(s) (3.2) from u_a (V) to w (m) as a control.StateSpace."""
        a, b, c, d = self.state_matrices()
        return control.ss(a, b, c, d, inputs=["u_a"], outputs=["w"])

    def transfer_function(self) -> control.TransferFunction:
        """G_w(s) (3.2) as a control.TransferFunction built from the modal sum."""
        s = control.tf("s")
        g = control.tf([self.residual], [1.0])
        for mode in self.modes:
            w = mode.natural_frequency
            g = g + mode.gain / (s**2 + 2.0 * mode.damping * w * s + w**2)  # (3.2)
        return g

    def charge_state_space(self) -> control.StateSpace:
        """G_q(s) = C_p (1 + alpha G_w(s)) (3.3) from u_a (V) to q (C)."""
        if self.charge is None:
            raise ValueError("this ModalModel has no charge model (3.3)")
        a, b, c, d = self.state_matrices()
        cp, alpha = self.charge.capacitance, self.charge.coupling
        return control.ss(a, b, cp * alpha * c, cp * (1.0 + alpha * d), inputs=["u_a"], outputs=["q"])

    def force_state_space(self) -> control.StateSpace:
        """G_f(s) = k_s (G_w(s) - k_f) (3.4) from u_a (V) to v_f (V)."""
        if self.force is None:
            raise ValueError("this ModalModel has no force-sensor model (3.4)")
        a, b, c, d = self.state_matrices()
        ks, kf = self.force.sensor_gain, self.force.feedthrough
        return control.ss(a, b, ks * c, ks * (d - kf), inputs=["u_a"], outputs=["v_f"])

    def frequency_response(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """G_w(j omega) evaluated directly from the closed form (3.2)."""
        jw = 1j * np.asarray(omega, dtype=float)
        g = np.full(jw.shape, self.residual, dtype=complex)
        for mode in self.modes:
            wn = mode.natural_frequency
            g += mode.gain / (jw**2 + 2.0 * mode.damping * wn * jw + wn**2)  # (3.2)
        return g

    def dc_gain(self) -> float:
        """G_w(0) = sum_i beta_i / omega_i^2 + D_r, m/V."""
        return float(sum(m.static_gain for m in self.modes) + self.residual)

    def step_response(self, t: ArrayLike) -> FloatArray:
        """Closed-form unit-step response of (3.2), w(t) for u_a = 1 V applied at t = 0."""
        tt = np.asarray(t, dtype=float)
        w = np.full(tt.shape, self.residual)
        for mode in self.modes:
            wn, z = mode.natural_frequency, mode.damping
            if z < 1.0:
                wd = wn * math.sqrt(1.0 - z * z)
                env = np.exp(-z * wn * tt)
                w += mode.static_gain * (1.0 - env * (np.cos(wd * tt) + z * wn / wd * np.sin(wd * tt)))
            elif z == 1.0:
                w += mode.static_gain * (1.0 - np.exp(-wn * tt) * (1.0 + wn * tt))
            else:
                r = math.sqrt(z * z - 1.0)
                p1, p2 = -wn * (z - r), -wn * (z + r)
                w += mode.static_gain * (1.0 + (p2 * np.exp(p1 * tt) - p1 * np.exp(p2 * tt)) / (p1 - p2))
        return w
