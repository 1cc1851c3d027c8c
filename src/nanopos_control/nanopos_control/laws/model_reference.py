"""Model reference control (MRC), thesis §3.4.7 and Appendix E.2: the synthesis (E.5)–(E.6) for
the integrator-augmented plant (3.50)/(6.3) and the fixed-parameter law (3.51)–(3.52).

The plant seen by the synthesis is G̃_p(s) = (1/s)·G_w(s)·W_r(s)·W_a(s) with the second-order
displacement model G_w = b_0/(s² + a_1 s + a_0) — the dominant mode truncated as in (3.49), or the
model (6.1) — and identical second-order Butterworth filters W_r = W_a (6.2): n_p = 7, Z_p = 1,
k_p = b_0 ω_c⁴. The reference model W_m is a Butterworth filter of order n_p with cut-off ω_m, and
Λ(s) = Λ_0(s) (Z_m = 1) has its n_p − 1 zeros on a Butterworth pattern of radius ω_l.

Numerics: the Sylvester system (E.6) written in rad/s is hopelessly scaled for n_p = 7 (its
coefficients span ω^0 … ω^13; condition number ~1e47). Every polynomial is therefore written in
the scaled Laplace variable s' = s/ω_ref (ω_ref = ω_m by default), where all coefficients are of
order one; the control-law parameters θ̃ are those of the same law in s', and the continuous
realisation in s follows by time-scaling (A, B) = ω_ref·(Ã, B̃). The law is never expanded back
into rad/s polynomial coefficients.

The implemented law moves the integrator of (3.50) into the feed-forward filter (3.51):
u = (1/s)·C̄(s)·(r − F̄(s)·y), with C̄ (E.7) and F̄ (E.8). Because C̄·F̄ = −(θ_2ᵀα + θ_3Λ)/(Λ − θ_1ᵀα),
the whole law has one denominator:

    u = [c_0 Λ(s) r + (θ_2ᵀα(s) + θ_3 Λ(s)) y] / [s (Λ(s) − θ_1ᵀα(s))],

a strictly proper, 7th-order, two-input law (inputs [r, displacement]).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import control
import numpy as np
import scipy.signal
from numpy.typing import NDArray

from nanopos_control.laws.base import LinearControlLaw

FloatArray = NDArray[np.float64]

PLANT_ORDER = 7  # n_p of (3.50)/(6.3): integrator + second-order G_w + two second-order filters
FILTER_ORDER = 2  # W_r = W_a are second-order Butterworth filters (6.2)


class ModeLike(Protocol):
    """A vibration mode of (3.2): β_i (m s⁻² V⁻¹), ζ_i, ω_i (rad/s); read-only (frozen Mode fits)."""

    @property
    def gain(self) -> float: ...

    @property
    def damping(self) -> float: ...

    @property
    def natural_frequency(self) -> float: ...


# --------------------------------------------------------------------------------------------
# Polynomial helpers in the scaled variable s' = s / ω_ref (coefficient arrays, highest power first)
# --------------------------------------------------------------------------------------------
def butterworth_polynomial(order: int, radius: float) -> FloatArray:
    """Monic polynomial whose zeros lie on a Butterworth pattern of the given radius."""
    _, den = scipy.signal.butter(order, radius, analog=True)
    return np.asarray(den, dtype=float) / float(den[0])


def second_order_filter_polynomial(cutoff: float) -> FloatArray:
    """Denominator s² + √2 ω_c s + ω_c² of the filters W_r = W_a (6.2)."""
    return np.array([1.0, np.sqrt(2.0) * cutoff, cutoff**2])


def augmented_plant_polynomials(
    gain: float, damping: float, stiffness: float, filter_cutoff: float, frequency_scale: float
) -> tuple[float, FloatArray]:
    """k̃_p and monic R̃_p(s') of G̃_p = (1/s) G_w W_r W_a (6.3) in the scaled variable.

    G_w = b_0/(s² + a_1 s + a_0) (6.1); W_r = W_a = ω_c²/(s² + √2 ω_c s + ω_c²) (6.2); Z_p = 1.
    """
    w = frequency_scale
    mech = np.array([1.0, damping / w, stiffness / w**2])  # (6.1) in s'
    wc = filter_cutoff / w
    filt = np.array([1.0, np.sqrt(2.0) * wc, wc**2])  # (6.2) in s'
    r_p = np.polymul(np.polymul(np.array([1.0, 0.0]), mech), np.polymul(filt, filt))  # (6.3)
    k_p = gain / w**3 * wc**4  # b_0 ω_c⁴ / ω^7 (wc is already ω_c/ω); relative degree 7, Z_p = 1
    return float(k_p), np.asarray(r_p, dtype=float)


# --------------------------------------------------------------------------------------------
# The synthesis (E.5)–(E.6)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelReferenceDesign:
    """θ̄_c = [θ_1ᵀ, θ_2ᵀ, θ_3, c_0] of (E.1) for the law written in s' = s/ω_ref.

    `theta1`, `theta2` multiply α̃(s') = [s'^(n_p−2), …, s', 1] filtered by 1/Λ̃(s'); `lambda_poly`
    is the monic Λ̃(s'). `sylvester_condition` is the 2-norm condition number of S in (E.6).
    """

    frequency_scale: float  # ω_ref, rad/s
    theta1: FloatArray  # θ_1, n_p − 1 entries (E.1)
    theta2: FloatArray  # θ_2, n_p − 1 entries (E.1)
    theta3: float  # θ_3 (E.1)
    c0: float  # c_0 = k_m/k_p (E.5)
    lambda_poly: FloatArray  # monic Λ̃(s'), degree n_p − 1 (E.3)
    sylvester_condition: float

    @property
    def plant_order(self) -> int:
        return int(self.lambda_poly.size)  # deg Λ = n_p − 1, so size = n_p

    def parameter_vector(self) -> FloatArray:
        """θ̄_c = [θ_1ᵀ, θ_2ᵀ, θ_3, c_0]ᵀ (scaled variable)."""
        return np.concatenate([self.theta1, self.theta2, [self.theta3, self.c0]])

    def controller_polynomials(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(N_r, N_y, D) in s' of u = (N_r r + N_y y)/D with the integrator of (3.51) in D.

        N_r = c_0 Λ̃, N_y = θ_2ᵀα̃ + θ_3 Λ̃, D = s'(Λ̃ − θ_1ᵀα̃)  (E.7), (E.8), (3.51), (3.52).
        The factor 1/ω_ref of 1/s = 1/(ω_ref s') is left to the realisation.
        """
        lam = self.lambda_poly
        n_r = self.c0 * lam
        n_y = self.theta3 * lam + np.concatenate([[0.0], self.theta2])
        den = np.concatenate([lam - np.concatenate([[0.0], self.theta1]), [0.0]])
        return n_r, n_y, den

    def controller_state_space(self) -> control.StateSpace:
        """u = (1/s)·C̄(s)·(r − F̄(s) y) in rad/s: inputs [r, y], output u (3.51)–(3.52).

        Observer canonical form of the scaled law, time-scaled to s (A, B multiplied by ω_ref),
        with the integrator's 1/ω_ref folded into B.
        """
        n_r, n_y, den = self.controller_polynomials()
        n = den.size - 1
        a = np.zeros((n, n))
        a[:, 0] = -den[1:]  # observer canonical form: first column −d_{n−1}, …, −d_0
        a[:-1, 1:] = np.eye(n - 1)
        b = np.column_stack([n_r, n_y])  # numerators have degree n − 1 (strictly proper law)
        c = np.zeros((1, n))
        c[0, 0] = 1.0
        w = self.frequency_scale
        # s' = s/ω: A = ω Ã, B = ω B̃; the integrator 1/s = (1/ω)(1/s') cancels the ω on B
        return control.ss(w * a, b, c, np.zeros((1, 2)))


def sylvester_system(
    plant_gain: float,
    plant_den: FloatArray,
    lambda_poly: FloatArray,
    model_den: FloatArray,
    plant_num: FloatArray | None = None,
    lambda0: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """S and p of (E.6) for the Bézout identity

        θ_1ᵀα R_p + k_p Z_p (θ_2ᵀα + θ_3 Λ) = Λ R_p − Z_p Λ_0 R_m,

    unknowns ordered θ_c = [θ_1ᵀ, θ_2ᵀ, θ_3]ᵀ; rows are the coefficients of s^(2n_p−2) … s^0.
    """
    r_p = np.asarray(plant_den, dtype=float)
    n_p = r_p.size - 1
    z_p = np.array([1.0]) if plant_num is None else np.asarray(plant_num, dtype=float)
    lam0 = np.asarray(lambda_poly, dtype=float) if lambda0 is None else np.asarray(lambda0, dtype=float)
    size = 2 * n_p - 1

    def padded(poly: FloatArray) -> FloatArray:
        poly = np.trim_zeros(np.asarray(poly, dtype=float), "f") if np.any(poly) else np.zeros(1)
        if poly.size > size:
            raise ValueError(
                f"polynomial of degree {poly.size - 1} exceeds the Bézout degree {size - 1} (E.6)"
            )
        return np.concatenate([np.zeros(size - poly.size), poly])

    columns = []
    for i in range(n_p - 1):  # α = [s^(n_p−2), …, 1] (E.2)
        monomial = np.zeros(n_p - 1 - i)
        monomial[0] = 1.0
        columns.append(padded(np.polymul(monomial, r_p)))  # θ_1 columns
    for i in range(n_p - 1):
        monomial = np.zeros(n_p - 1 - i)
        monomial[0] = 1.0
        columns.append(padded(plant_gain * np.polymul(monomial, z_p)))  # θ_2 columns
    columns.append(padded(plant_gain * np.polymul(z_p, lambda_poly)))  # θ_3 column
    s = np.column_stack(columns)
    rhs = np.polysub(np.polymul(lambda_poly, r_p), np.polymul(np.polymul(z_p, lam0), model_den))
    rhs_full = np.concatenate([np.zeros(max(0, 2 * n_p - rhs.size)), rhs])
    if abs(rhs_full[0]) > 1e-9 * max(1.0, float(np.max(np.abs(rhs_full)))):
        raise ValueError("Λ R_p and Z_p Λ_0 R_m must both be monic of degree 2 n_p − 1 (E.6)")
    return s, rhs_full[1:]


class ModelReferenceMap:
    """The map θ_p = (b_0, a_1, a_0) → θ̄_c of (E.5)–(E.6) for fixed ω_c, ω_m, ω_l (rad/s).

    With Z_p = 1 and the k_p-columns equilibrated, S and p of (E.6) are affine in (a_1, a_0):
    R_p = s(s² + a_1 s + a_0)F(s)², F the filter polynomial of (6.2). The pieces are built once in
    the scaled variable, so each map is one 13×13 solve (the adaptive law calls it every frame).
    S is the Sylvester matrix of R_p and the constant Z_p = 1, hence never singular.
    """

    def __init__(
        self,
        filter_cutoff: float,
        reference_model_cutoff: float,
        observer_cutoff: float,
        frequency_scale: float | None = None,
    ) -> None:
        w = float(reference_model_cutoff if frequency_scale is None else frequency_scale)
        self.frequency_scale = w
        self.filter_cutoff = float(filter_cutoff)
        self.lambda_poly = butterworth_polynomial(PLANT_ORDER - 1, observer_cutoff / w)  # (E.3), Λ = Λ_0
        r_m = butterworth_polynomial(PLANT_ORDER, reference_model_cutoff / w)  # W_m = k_m / R_m
        self.k_m = (reference_model_cutoff / w) ** PLANT_ORDER  # unit DC gain
        pieces = []
        for a1, a0 in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):  # scaled a_1/ω, a_0/ω²
            _, r_p = augmented_plant_polynomials(1.0, a1 * w, a0 * w**2, filter_cutoff, w)
            # (E.6) with the k_p-columns equilibrated: unknowns [θ_1, k_p θ_2, k_p θ_3]
            pieces.append(sylvester_system(1.0, r_p, self.lambda_poly, r_m))
        (s0, p0), (s1, p1), (s2, p2) = pieces
        self._s = (s0, s1 - s0, s2 - s0)
        self._p = (p0, p1 - p0, p2 - p0)

    @property
    def sylvester_terms(self) -> tuple[tuple[FloatArray, ...], tuple[FloatArray, ...]]:
        """((S0, S1, S2), (p0, p1, p2)) of (E.6): S = S0 + (a_1/w) S1 + (a_0/w²) S2, p likewise (what a C
        export of the map tabulates)."""
        return self._s, self._p

    def sylvester(self, plant_damping: float, plant_stiffness: float) -> tuple[FloatArray, FloatArray]:
        """S and p of (E.6) (k_p-columns equilibrated) in the scaled variable."""
        w = self.frequency_scale
        a1, a0 = plant_damping / w, plant_stiffness / w**2
        s = self._s[0] + a1 * self._s[1] + a0 * self._s[2]
        p = self._p[0] + a1 * self._p[1] + a0 * self._p[2]
        return s, p

    def design(
        self, plant_gain: float, plant_damping: float, plant_stiffness: float, condition: bool = True
    ) -> ModelReferenceDesign:
        """θ̄_c for the plant (6.3) with G_w = b_0/(s² + a_1 s + a_0); ValueError if not finite.

        `condition=False` skips the condition number (reported as NaN), the costly part.
        """
        w = self.frequency_scale
        k_p = plant_gain * (self.filter_cutoff / w) ** 4 / w**3  # b_0 ω_c⁴ / ω^7 in s'
        if not (np.isfinite(k_p) and k_p != 0.0 and np.isfinite(plant_damping) and np.isfinite(plant_stiffness)):
            raise ValueError(
                f"plant (b0={plant_gain!r}, a1={plant_damping!r}, a0={plant_stiffness!r}) must be finite "
                "with b0 != 0 (E.5)"
            )
        s, p = self.sylvester(plant_damping, plant_stiffness)
        cond = float(np.linalg.cond(s)) if condition else float("nan")
        if condition and not (np.isfinite(cond) and cond < 1e12):
            raise ValueError(f"Sylvester matrix of (E.6) is singular to working precision (condition {cond:.3g})")
        theta_c = np.asarray(np.linalg.solve(s, p), dtype=np.float64)  # (E.6)
        if not np.all(np.isfinite(theta_c)):
            raise ValueError("(E.6) gave non-finite control-law parameters")
        n = PLANT_ORDER - 1
        return ModelReferenceDesign(
            frequency_scale=w,
            theta1=np.asarray(theta_c[:n], dtype=np.float64),
            theta2=np.asarray(theta_c[n : 2 * n] / k_p, dtype=np.float64),
            theta3=float(theta_c[2 * n] / k_p),
            c0=self.k_m / k_p,  # (E.5)
            lambda_poly=self.lambda_poly,
            sylvester_condition=cond,
        )


def synthesize(
    plant_gain: float,
    plant_damping: float,
    plant_stiffness: float,
    filter_cutoff: float,
    reference_model_cutoff: float,
    observer_cutoff: float,
    frequency_scale: float | None = None,
) -> ModelReferenceDesign:
    """The map θ → θ̄_c of (E.5)–(E.6) for the augmented plant (6.3), all arguments in SI (rad/s).

    W_m: Butterworth of order n_p = 7 at ω_m (k_m = ω_m⁷); Λ: Butterworth pattern of order 6 at ω_l.
    Raises ValueError for a non-finite or zero plant gain, or a singular Sylvester matrix.
    """
    mapping = ModelReferenceMap(filter_cutoff, reference_model_cutoff, observer_cutoff, frequency_scale)
    return mapping.design(plant_gain, plant_damping, plant_stiffness)


def reference_model(reference_model_cutoff: float) -> control.TransferFunction:
    """W_m(s): unit-DC-gain Butterworth filter of order n_p = 7 with cut-off ω_m (rad/s)."""
    num, den = scipy.signal.butter(PLANT_ORDER, reference_model_cutoff, analog=True)
    return control.tf(num, den)


def truncated_dominant_mode(
    modes: Sequence[ModeLike], dominant_index: int, residual: float = 0.0
) -> tuple[float, float, float]:
    """(b_0, a_1, a_0) of (3.49): the dominant mode scaled to the static gain G_d(0) of (3.2).

    G̃_w = G_d(0)/(β_d/ω_d²) · β_d/(s² + 2ζ_d ω_d s + ω_d²), G_d(0) = Σ β_i/ω_i² + D_r.
    """
    dc_gain = sum(m.gain / m.natural_frequency**2 for m in modes) + residual  # G_d(0) of (3.2)
    dominant = modes[dominant_index]
    w_d = dominant.natural_frequency
    return dc_gain * w_d**2, 2.0 * dominant.damping * w_d, w_d**2  # (3.49)


# --------------------------------------------------------------------------------------------
# The law
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelReferenceParams:
    """MRC tuning θ_c = [ω_c, ω_m, ω_l] (Table 3.7 / 6.2) and the nominal plant (3.49)/(6.1), SI."""

    plant_gain: float  # b_0, m s⁻² V⁻¹ (3.49)/(6.1)
    plant_damping: float  # a_1 = 2ζω_0, 1/s (6.1)
    plant_stiffness: float  # a_0 = ω_0², 1/s² (6.1)
    filter_cutoff_hz: float  # ω_c/2π of W_r = W_a (6.2), Hz
    reference_model_cutoff_hz: float  # ω_m/2π of the Butterworth W_m, Hz
    observer_cutoff_hz: float  # ω_l/2π, radius of the Butterworth pattern of Λ, Hz

    def validated(self) -> ModelReferenceParams:
        """Return self, or raise ValueError naming the field, its value and the equation."""
        checks = (
            ("plant_gain", self.plant_gain, "(6.1): b_0 > 0 (k_p sign known, E.1)"),
            ("plant_stiffness", self.plant_stiffness, "(6.1): a_0 > 0"),
            ("filter_cutoff_hz", self.filter_cutoff_hz, "(6.2): ω_c > 0"),
            ("reference_model_cutoff_hz", self.reference_model_cutoff_hz, "(E.4): ω_m > 0"),
            ("observer_cutoff_hz", self.observer_cutoff_hz, "(E.3): ω_l > 0 (Λ Hurwitz)"),
        )
        for name, value, rule in checks:
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 {rule}, got {value!r}")
        if not np.isfinite(self.plant_damping):
            raise ValueError(f"plant_damping must be finite (6.1), got {self.plant_damping!r}")
        return self

    @classmethod
    def table_3_7(cls, modes: Sequence[ModeLike] | None = None, dominant_index: int = 1) -> ModelReferenceParams:
        """Table 3.7 tuning on the truncated Table 3.1 model (3.49) (dominant piston mode i = 2).

        `modes` defaults to the modes of the `table_3_1` stage preset."""
        if modes is None:
            from nanopos_plant.models.presets import get_preset

            chosen: Sequence[ModeLike] = get_preset("table_3_1").model.modes
        else:
            chosen = modes
        b0, a1, a0 = truncated_dominant_mode(chosen, dominant_index)
        return cls(b0, a1, a0, filter_cutoff_hz=3000.0, reference_model_cutoff_hz=2000.0,
                   observer_cutoff_hz=2250.0)

    @classmethod
    def table_6_2_preset(cls, preset: str = "table_6_1_payload") -> ModelReferenceParams:
        """Table 6.2 tuning on the one-mode model (6.1) of a stage preset (Table 6.1 by default)."""
        from nanopos_plant.models.presets import get_preset

        mode = get_preset(preset).model.modes[0]
        w0 = mode.natural_frequency
        return cls.table_6_2(mode.gain, 2.0 * mode.damping * w0, w0**2)

    @classmethod
    def table_6_2(cls, gain: float, damping: float, stiffness: float) -> ModelReferenceParams:
        """Table 6.2 tuning on a model (6.1) with b_0, a_1, a_0 (e.g. Table 6.1, in SI)."""
        return cls(gain, damping, stiffness, filter_cutoff_hz=1100.0, reference_model_cutoff_hz=900.0,
                   observer_cutoff_hz=900.0)


class ModelReferenceControl(LinearControlLaw):
    """MRC u = (1/s) C̄(s) (r − F̄(s) y) (3.51)–(3.52); inputs [r, displacement], output u_a (V).

    The measured displacement is the anti-aliased sensor signal y_m, so the designed closed loop
    r → y_m equals W_m when the stage matches the nominal model; the law relies on the stage's
    W_r = W_a being second-order Butterworth filters at `filter_cutoff_hz` (stage_requirements).
    """

    measurement_channels = ("displacement",)

    def __init__(self, params: ModelReferenceParams, sample_rate_hz: float) -> None:
        self._params = params.validated()
        self._design = self._synthesize(self._params)
        super().__init__(sample_rate_hz)

    @staticmethod
    def _synthesize(params: ModelReferenceParams) -> ModelReferenceDesign:
        two_pi = 2.0 * np.pi
        return synthesize(
            params.plant_gain,
            params.plant_damping,
            params.plant_stiffness,
            two_pi * params.filter_cutoff_hz,
            two_pi * params.reference_model_cutoff_hz,
            two_pi * params.observer_cutoff_hz,
        )

    @property
    def params(self) -> ModelReferenceParams:
        return self._params

    @property
    def design(self) -> ModelReferenceDesign:
        """θ̄_c of the current parameters (scaled variable, see the module docstring)."""
        return self._design

    def with_params(self, new: ModelReferenceParams) -> ModelReferenceControl:
        """A new law with `new` parameters at the same sample rate (state starts from zero)."""
        return ModelReferenceControl(new, self.sample_rate_hz)

    def set_params(self, new: ModelReferenceParams) -> None:
        """Swap the parameters in place (at a frame boundary); nothing changes if `new` is invalid."""
        design = self._synthesize(new.validated())
        self._params, self._design = new, design
        self._rebuild()

    def controller_lti(self) -> control.StateSpace:
        return self._design.controller_state_space()

    def reference_model(self) -> control.TransferFunction:
        """W_m(s), the designed closed loop r → y_m."""
        return reference_model(2.0 * np.pi * self._params.reference_model_cutoff_hz)

    def nominal_plant(self) -> control.TransferFunction:
        """W_a G_w W_r from u to y_m of the nominal model (6.1)–(6.2), without the integrator."""
        p = self._params
        wc = 2.0 * np.pi * p.filter_cutoff_hz
        w_f = control.tf([wc**2], second_order_filter_polynomial(wc))
        g_w = control.tf([p.plant_gain], [1.0, p.plant_damping, p.plant_stiffness])
        return w_f * g_w * w_f

    def stage_requirements(self) -> dict[str, Any]:
        return {"filter_order": FILTER_ORDER, "filter_cutoff_hz": self._params.filter_cutoff_hz}
