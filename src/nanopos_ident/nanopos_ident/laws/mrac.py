"""Indirect model reference adaptive control (MRAC), thesis chapter 6 and Appendix E.1.

Control law (E.1) on the integrator-augmented plant (6.3), implemented as in §6.4.1 (fig. 6.5):
the integrator is software, the filters W_r, W_a and the stage are physical,

    v = θ_1ᵀ (α/Λ) v + θ_2ᵀ (α/Λ) y + θ_3 y + c_0 r,      u = (1/s) v            (E.1), §6.4.1

with α(s) = [s⁵, …, 1] (E.2), Λ of degree 6 on a Butterworth pattern of radius ω_l (E.3) and
W_m a 7th-order Butterworth at ω_m; (1/s)·v is the plant input of (6.3), so the filter α/Λ is
fed with v (the input of G̃_p), and u is the actuator command (V, u_a scale). The filter bank
α/Λ is LTI, so time-varying θ̄_c only scales its outputs (the point of the structure of
fig. E.1). The filters are written in s' = s/ω_m like the MRC synthesis (nanopos_control
.laws.model_reference), and the whole bank [α/Λ v, α/Λ y, ∫v] is discretised once with the
bilinear map; the one algebraic loop (the discrete α/Λ has a direct term) is solved per
sample. With frozen parameters this is exactly the Tustin discretisation of the MRC law, so the
fixed-parameter mode and `ModelReferenceControl` give the same numbers.

Adaptive law: the integral adaptive law (D.5)–(D.6) of nanopos_ident.laws.integral_adaptive on
θ_p = (b_0, a_1, a_0) of (6.1), fed with z = s² W_p y_m and φ = [W_r W_a W_p u, −s W_p y_m,
−W_p y_m] (§6.4.2, nanopos_ident.laws.regressor), W_p the pre-filter (6.6). Tuning of §6.4.2:
κ_f = 2, α_0 = 0.001, Γ = diag(5e6, 5e1, 5e7) in the thesis' µm units (converted to SI).

Parameter map θ_p → θ → θ̄_c: R_p = s (s² + a_1 s + a_0)(s² + √2 ω_c s + ω_c²)², k_p = b_0 ω_c⁴,
then (E.5)–(E.6). It runs in `update_controller()` — automatically every
`controller_update_samples` samples and callable at any frame boundary.

Safeguards: estimates are projected to `bounds` by the adaptive law (warn); a non-finite update
is rejected and the last good estimate kept (error); a blown-up information matrix R (its
normalised trace far above the bound 1/κ_f that (D.6) implies) restarts the adaptive law from
the parameters the control law is using (error); a failed map (singular (E.6), non-finite
θ̄_c, ill-posed algebraic loop) keeps the last good θ̄_c (error). A non-finite measurement holds
the last command and leaves every state untouched (error). A command beyond `command_limit_v`
(a diverging loop) holds the last command and restarts the law and the adaptive law from theta0
(error). The adaptive law is also restarted from the parameters in use (error) when its
θ-dynamics get too stiff for its integrator (λ_max(ΓR)·T_s near RK4's bound 2.785 — with the
§6.4.2 tuning this happens for a 6 µm, 50 Hz triangle after ~1.6 s, as R accumulates) or when
θ_p moves faster than `max_estimate_rate` (off by default: the start-up transient of a₁ is legitimately
fast). `status` says which, and why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_control.laws.model_reference import (
    PLANT_ORDER,
    ModelReferenceDesign,
    ModelReferenceMap,
    butterworth_polynomial,
)
from nanopos_ident.laws.integral_adaptive import IntegralAdaptiveLaw, IntegralAdaptiveParams
from nanopos_ident.laws.prefilters import Chapter6PrefilterParams, signal_chain_filter
from nanopos_ident.laws.projection import ParameterBounds
from nanopos_ident.laws.regressor import MICROMETRE, EstimateTrace, RegressorFilter, gain_matrix_to_si
from nanopos_plant.models.samples import ReferenceSample, StageSample

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi
STATUS_LEVELS = ("ok", "warn", "error")
# The integral adaptive law integrates θ̇ = −Γ(Rθ + Q) with classical RK4, stable on the negative
# real axis for λ·T_s < 2.785; R grows with the excitation, so λ_max(ΓR) can cross it (§6.4.2:
# "depending on the selected numerical integration scheme and step size, the adaptive law can
# become unstable"). The MRAC acts at 90 % of the bound.
RK4_STABILITY_LIMIT = 2.785
STABILITY_MARGIN = 0.9


@dataclass(frozen=True)
class MracStatus:
    """Health of the MRAC at the latest controller update (what the node publishes)."""

    level: str = "ok"  # "ok" | "warn" | "error"
    reason: str = ""
    updates: int = 0  # successful θ_p → θ̄_c maps since reset
    rejected_updates: int = 0  # maps refused (last good θ̄_c kept)
    projected_samples: int = 0  # adaptive-law samples clipped to the bounds since reset
    rejected_samples: int = 0  # adaptive-law samples rejected as non-finite since reset


@dataclass(frozen=True)
class MracParams:
    """Chapter 6 MRAC: control-law tuning (Table 6.2), adaptive law and pre-filter (§6.4.2), SI."""

    theta0: tuple[float, float, float]  # initial θ_p = (b_0 m s⁻² V⁻¹, a_1 1/s, a_0 1/s²) (6.1)
    filter_cutoff_hz: float = 1100.0  # ω_c/2π of W_r = W_a (6.2), Table 6.2
    reference_model_cutoff_hz: float = 900.0  # ω_m/2π, Table 6.2
    observer_cutoff_hz: float = 900.0  # ω_l/2π, Table 6.2
    reference_frequency_hz: float = 50.0  # f_r, centre of W_2 in (6.6)
    adaptive_gain_thesis: tuple[float, float, float] = (5e6, 5e1, 5e7)  # Γ, thesis' µm units, §6.4.2
    forgetting_factor: float = 2.0  # κ_f, 1/s (D.5), §6.4.2
    alpha0: float = 1e-3  # α_0 of (D.6), thesis' µm units, §6.4.2
    prefilter_order: int = 3  # source: assumed, not in the thesis: the band-pass order of (6.6) is not printed
    band2_gain: float = 0.01  # k_2 of (6.6)
    bounds: ParameterBounds | None = None  # projection box for θ_p; None → `default_bounds(theta0)`
    adaptive: bool = True  # False: fixed-parameter MRC with θ_p = theta0
    controller_update_samples: int = 40  # θ_p → θ̄_c every N samples (0: only on update_controller())
    length_unit: float = MICROMETRE  # length unit of the thesis tuning Γ, α_0 (µm)
    command_limit_v: float = 1e3  # |u| beyond this means the loop diverged (amplifier limit is 110 V)
    max_estimate_rate: float = math.inf  # 1/s: a faster relative change of θ_p counts as divergence (off)

    def validated(self) -> MracParams:
        """Self, or ValueError naming the field, the value and the equation."""
        th = tuple(self.theta0)
        if len(th) != 3 or not all(math.isfinite(v) for v in th):
            raise ValueError(f"theta0 must be 3 finite numbers (b0, a1, a0) (6.1), got {self.theta0!r}")
        if not th[0] > 0:
            raise ValueError(f"theta0 b0 must be > 0 (sign of k_p known, E.1), got {th[0]!r}")
        if not th[2] > 0:
            raise ValueError(f"theta0 a0 must be > 0 (6.1), got {th[2]!r}")
        for name, rule in (
            ("filter_cutoff_hz", "(6.2)"),
            ("reference_model_cutoff_hz", "(E.4)"),
            ("observer_cutoff_hz", "(E.3)"),
            ("forgetting_factor", "(D.5)"),
            ("alpha0", "(D.6)"),
            ("length_unit", "§6.4.2"),
            ("command_limit_v", "(E.1)"),
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 {rule}, got {value!r}")
        if not (self.max_estimate_rate > 0):  # inf switches the rate guard off
            raise ValueError(f"max_estimate_rate must be > 0 1/s (inf: off) (D.5), got {self.max_estimate_rate!r}")
        if len(self.adaptive_gain_thesis) != 3 or not all(
            math.isfinite(g) and g > 0 for g in self.adaptive_gain_thesis
        ):
            raise ValueError(
                f"adaptive_gain_thesis must be 3 values > 0 (Γ > 0, D.5), got {self.adaptive_gain_thesis!r}"
            )
        if int(self.controller_update_samples) != self.controller_update_samples or self.controller_update_samples < 0:
            raise ValueError(
                f"controller_update_samples must be an integer >= 0, got {self.controller_update_samples!r}"
            )
        self.prefilter().validated()
        if self.bounds is not None:
            self.bounds.validated()
        return self

    def prefilter(self) -> Chapter6PrefilterParams:
        """W_p = W_1 + k_2 W_2 of (6.6) for this reference frequency."""
        return Chapter6PrefilterParams(
            reference_frequency_hz=self.reference_frequency_hz, band2_gain=self.band2_gain, order=self.prefilter_order
        )

    def resolved_bounds(self) -> ParameterBounds:
        return self.bounds if self.bounds is not None else default_bounds(self.theta0)

    def estimator_params(self) -> IntegralAdaptiveParams:
        """The integral adaptive law (D.5)–(D.6) in SI from the thesis tuning of §6.4.2."""
        gamma = gain_matrix_to_si(np.asarray(self.adaptive_gain_thesis, dtype=float), self.length_unit)
        norm = gain_matrix_to_si(np.full(3, float(self.alpha0)), self.length_unit)
        return IntegralAdaptiveParams(
            adaptive_gain=tuple(float(v) for v in gamma),  # type: ignore[arg-type]
            forgetting_factor=float(self.forgetting_factor),
            normalization=tuple(float(v) for v in norm),  # type: ignore[arg-type]
            theta0=tuple(float(v) for v in self.theta0),  # type: ignore[arg-type]
            bounds=self.resolved_bounds(),
        ).validated()


def default_bounds(theta0: ArrayLike) -> ParameterBounds:
    """Physical box around a nominal θ_p = (b_0, a_1, a_0) of (6.1).

    b_0 within a factor 10 of nominal (the effective gain varies by < 2x with amplitude, fig. 6.2;
    a payload changes it by ~20 %, Table 6.1); a_1 ≥ 0 (a passive structure) and ζ ≤ 1; the
    natural frequency within a factor 3 of nominal.
    """
    b0, _, a0 = (float(v) for v in np.asarray(theta0, dtype=float).reshape(3))
    w0 = math.sqrt(a0)
    return ParameterBounds(
        lower=(0.1 * b0, 0.0, (w0 / 3.0) ** 2),
        upper=(10.0 * b0, 2.0 * 3.0 * w0, (3.0 * w0) ** 2),
    ).validated()


@dataclass
class _Gains:
    """θ̄_c folded into the discrete filter bank: v = (w_x·x + w_y y + c_0 r)/den."""

    design: ModelReferenceDesign
    theta_p: FloatArray
    w_x: FloatArray = field(repr=False)
    w_y: float
    c0: float
    den: float


class ModelReferenceAdaptiveControl:
    """Indirect MRAC of chapter 6: `step(reference, measurement) -> u_a` (V) at `sample_rate_hz`.

    Attributes a node publishes: `theta_p` (current estimate), `controller_theta_p` (the estimate
    the control law currently uses), `status` (MracStatus). Frame-boundary hooks:
    `update_controller()`, `set_params(new)`.
    """

    measurement_channels: tuple[str, ...] = ("displacement",)

    def __init__(self, params: MracParams, sample_rate_hz: float) -> None:
        if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.sample_rate_hz = float(sample_rate_hz)
        self._params = params.validated()
        self._build()

    # -- construction -------------------------------------------------------------------------
    def _build(self) -> None:
        p = self._params
        self._w_m = TWO_PI * p.reference_model_cutoff_hz
        self._w_c = TWO_PI * p.filter_cutoff_hz
        self._w_l = TWO_PI * p.observer_cutoff_hz
        self._filter_bank()
        self._mapping = ModelReferenceMap(self._w_c, self._w_m, self._w_l, frequency_scale=self._w_m)
        self._estimator = IntegralAdaptiveLaw(p.estimator_params(), self.sample_rate_hz)
        self._regressor = RegressorFilter(
            p.prefilter().transfer_function(), signal_chain_filter(p.filter_cutoff_hz, 2), self.sample_rate_hz
        )
        gains = self._map(np.asarray(p.theta0, dtype=float))
        if isinstance(gains, str):
            raise ValueError(f"theta0 {p.theta0!r} gives no model reference law: {gains}")
        self._gains = gains
        self.reset()

    def _filter_bank(self) -> None:
        """Tustin discretisation of [α/Λ v, α/Λ y, ∫v] from [v, y] (E.1), in s' = s/ω_m."""
        n = PLANT_ORDER - 1
        lam = butterworth_polynomial(n, self._w_l / self._w_m)  # Λ̃(s') (E.3)
        comp = np.zeros((n, n))
        comp[0, :] = -lam[1:]  # controllable canonical form: x = [s'^5, …, 1]/Λ̃ · input = α̃/Λ̃
        comp[1:, :-1] = np.eye(n - 1)
        e1 = np.zeros(n)
        e1[0] = 1.0
        w = self._w_m
        a = np.zeros((2 * n + 1, 2 * n + 1))
        b = np.zeros((2 * n + 1, 2))
        a[:n, :n] = w * comp  # s = ω s': time-scaled realisation
        a[n : 2 * n, n : 2 * n] = w * comp
        b[:n, 0] = w * e1  # α/Λ v
        b[n : 2 * n, 1] = w * e1  # α/Λ y
        b[2 * n, 0] = 1.0  # u = ∫ v (§6.4.1)
        c = np.eye(2 * n + 1)
        d = np.zeros((2 * n + 1, 2))
        bank = control.c2d(control.ss(a, b, c, d), 1.0 / self.sample_rate_hz, method="tustin")
        self._ad = np.asarray(bank.A, dtype=float)
        self._bd = np.asarray(bank.B, dtype=float)
        self._cd = np.asarray(bank.C, dtype=float)
        self._dd = np.asarray(bank.D, dtype=float)
        self._n = n

    @property
    def regressor(self) -> RegressorFilter:
        """The regressor filters of the adaptive law (6.x), as the law runs them."""
        return self._regressor

    @property
    def mapping(self) -> ModelReferenceMap:
        """The θ_p → θ̄_c map (E.5)–(E.6) for the law's cut-offs."""
        return self._mapping

    @property
    def order(self) -> int:
        """n: θ_1, θ_2 have n entries, the control law's filter bank 2n + 1 states."""
        return self._n

    @property
    def filter_bank(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(A_d, B_d, C_d, D_d) of the Tustin filter bank [α/Λ v, α/Λ y, ∫v] from [v, y] (E.1)."""
        return self._ad, self._bd, self._cd, self._dd

    def map_gains(self, theta_p: FloatArray) -> _Gains | str:
        """The control gains θ̄_c for plant estimates θ_p (E.5)–(E.6); a reason string when it fails."""
        return self._map(theta_p)

    def _map(self, theta_p: FloatArray) -> _Gains | str:
        """θ_p → θ → θ̄_c (E.5)–(E.6) folded into the bank; a reason string when it fails."""
        b0, a1, a0 = (float(v) for v in theta_p)
        if not all(math.isfinite(v) for v in (b0, a1, a0)):
            return f"non-finite estimate {tuple(theta_p)}"
        try:
            design = self._mapping.design(b0, a1, a0, condition=False)  # (E.5)–(E.6)
        except (ValueError, np.linalg.LinAlgError) as err:
            return str(err)
        n = self._n
        th1, th2 = design.theta1, design.theta2
        c1, c2, d1, d2 = self._cd[:n], self._cd[n : 2 * n], self._dd[:n], self._dd[n : 2 * n]
        w_x = th1 @ c1 + th2 @ c2
        w_y = float(th1 @ d1[:, 1] + th2 @ d2[:, 1] + design.theta3)
        den = float(1.0 - th1 @ d1[:, 0] - th2 @ d2[:, 0])  # algebraic loop through α/Λ's direct term
        values = np.concatenate([w_x, [w_y, design.c0, den]])
        if not np.all(np.isfinite(values)):
            return "non-finite control-law parameters from (E.6)"
        if abs(den) < 1e-6:
            return f"ill-posed algebraic loop of the discrete law (1 - θ1ᵀd = {den:.3g})"
        return _Gains(design, np.array([b0, a1, a0]), np.asarray(w_x, dtype=float), w_y, float(design.c0), den)

    # -- public face ----------------------------------------------------------------------------
    @property
    def params(self) -> MracParams:
        return self._params

    @property
    def estimator(self) -> IntegralAdaptiveLaw:
        return self._estimator

    @property
    def theta_p(self) -> FloatArray:
        """Current estimate θ_p = (b_0, a_1, a_0) (SI); theta0 in the fixed-parameter mode."""
        if not self._params.adaptive:
            return np.asarray(self._params.theta0, dtype=float)
        self._flush()
        return self._estimator.theta

    @property
    def controller_theta_p(self) -> FloatArray:
        """The θ_p the control law is built from (the last good map)."""
        return self._gains.theta_p.copy()

    @property
    def design(self) -> ModelReferenceDesign:
        """θ̄_c in use (scaled variable s' = s/ω_m)."""
        return self._gains.design

    @property
    def status(self) -> MracStatus:
        """Level and reason of the latest frame (worse flags show at once); counters are live."""
        return replace(
            self._status,
            updates=self._updates,
            rejected_updates=self._rejected_updates,
            projected_samples=self._total_counts[0],
            rejected_samples=self._total_counts[1],
        )

    def reset(self) -> None:
        """Zero the filter bank, the integrator and the regressor; restart the adaptive law at theta0."""
        self._x = np.zeros(self._ad.shape[0])
        self._buf = np.zeros((max(1, self._params.controller_update_samples, 1000), 2))
        self._n_buf = 0
        self._trace: EstimateTrace | None = None
        self._u_last = 0.0
        self._k = 0
        self._regressor.reset()
        self._estimator.reset()
        gains = self._map(np.asarray(self._params.theta0, dtype=float))
        if not isinstance(gains, str):
            self._gains = gains
        self._status = MracStatus()
        self._updates = self._rejected_updates = 0
        self._k_mapped = 0
        self._last_counts = (0, 0)  # adaptive law's (projected, rejected) counts at the last check
        self._total_counts = (0, 0)  # the same, accumulated over restarts of the adaptive law
        self._pending: list[tuple[str, str]] = []

    def with_params(self, new: MracParams) -> ModelReferenceAdaptiveControl:
        return ModelReferenceAdaptiveControl(new, self.sample_rate_hz)

    def set_params(self, new: MracParams) -> None:
        """Apply `new` at a frame boundary; nothing changes if it is invalid.

        Adaptive-law tuning, bounds, the adaptive flag and the update interval apply in place and
        keep every state; a new reference frequency rebuilds the pre-filter; new cut-offs
        (structure of (6.3), (E.3)) or a new theta0 rebuild and reset the law.
        """
        new = new.validated()
        self._flush()
        old = self._params
        structural = (old.filter_cutoff_hz, old.reference_model_cutoff_hz, old.observer_cutoff_hz, old.theta0)
        if structural != (new.filter_cutoff_hz, new.reference_model_cutoff_hz, new.observer_cutoff_hz, new.theta0):
            rebuilt = ModelReferenceAdaptiveControl(new, self.sample_rate_hz)
            self.__dict__.update(rebuilt.__dict__)
            return
        est_params = new.estimator_params()
        prefilter_changed = new.prefilter() != old.prefilter()
        regressor = (
            RegressorFilter(new.prefilter().transfer_function(), signal_chain_filter(new.filter_cutoff_hz, 2),
                            self.sample_rate_hz)
            if prefilter_changed else self._regressor
        )
        self._estimator.set_params(est_params)
        self._regressor = regressor
        if old.adaptive and not new.adaptive:
            gains = self._map(np.asarray(new.theta0, dtype=float))
            if not isinstance(gains, str):
                self._gains = gains
        self._params = new

    def stage_requirements(self) -> dict[str, Any]:
        """W_r = W_a second-order Butterworth at ω_c, as the plant model (6.2)–(6.3) assumes."""
        return {"filter_order": 2, "filter_cutoff_hz": self._params.filter_cutoff_hz}

    def controller_lti(self) -> control.StateSpace:
        """The law frozen at its current θ̄_c: inputs [r, displacement], output u_a (3.51)–(3.52)."""
        return self._gains.design.controller_state_space()

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        """u_a,k from r_k and y_k: control law (E.1), then the adaptive law for the next samples."""
        r = float(reference.position)
        y = float(measurement.displacement)
        if not (math.isfinite(r) and math.isfinite(y)):
            self._flag("error", f"non-finite input (r={r}, y={y}): command held at {self._u_last:.6g} V")
            return self._u_last
        g = self._gains
        x = self._x
        v = (float(g.w_x @ x) + g.w_y * y + g.c0 * r) / g.den  # (E.1)
        u = float(self._cd[-1] @ x + self._dd[-1, 0] * v)  # u = (1/s) v (§6.4.1)
        if not (math.isfinite(v) and math.isfinite(u) and abs(u) <= self._params.command_limit_v):
            self._recover(u)
            return self._u_last
        self._x = self._ad @ x + self._bd[:, 0] * v + self._bd[:, 1] * y
        self._u_last = u
        if self._params.adaptive:
            # The adaptive law only acts on the control law through update_controller(), so the
            # samples of a frame are buffered and run through the compiled batch faces there.
            self._buf[self._n_buf, 0] = u
            self._buf[self._n_buf, 1] = y
            self._n_buf += 1
            if self._n_buf == self._buf.shape[0]:
                self._flush()
        self._k += 1
        n_update = self._params.controller_update_samples
        if n_update and self._k % n_update == 0:
            self._update_law()
        return u

    def _recover(self, u: float) -> None:
        """The loop diverged: back to the nominal law at theta0, bank restarted holding the command."""
        theta0 = np.asarray(self._params.theta0, dtype=float)
        nominal = self._map(theta0)
        if not isinstance(nominal, str):
            self._gains = nominal
        self._x = np.zeros(self._ad.shape[0])
        # integrator state chosen so that u (= C x + D v with v = 0 at x = 0) equals the held command
        self._x[-1] = self._u_last / self._cd[-1, -1]
        self._n_buf = 0
        self._regressor.reset()
        self._estimator.reset(theta0=theta0)
        self._flag("error", f"control signal diverged (u = {u:.3g} V, limit {self._params.command_limit_v:g} V): "
                            "command held, law and adaptive law restarted from theta0")

    def _flush(self) -> None:
        """Run the buffered (u_k, y_k) through the regressor filters and the adaptive law (D.5)–(D.6)."""
        n = self._n_buf
        self._n_buf = 0
        if n == 0:
            return
        u, y = self._buf[:n, 0], self._buf[:n, 1]
        z, phi = self._regressor.batch(u, y)  # z = s² W_p y_m, φ = [W_r W_a W_p u, −s W_p y_m, −W_p y_m]
        if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(z))):
            self._regressor.reset()
            self._flag("error", "non-finite regressor: pre-filter states reset, samples skipped")
            return
        self._trace = self._estimator.batch(phi, z)  # projected to the bounds, non-finite rejected

    @property
    def last_trace(self) -> EstimateTrace | None:
        """Per-sample θ_p of the latest processed block (None before the first)."""
        self._flush()
        return self._trace

    def update_controller(self) -> MracStatus:
        """Map the current θ_p to θ̄_c (E.5)–(E.6) and publish the status of the frame since the last call.

        Called at frame boundaries (the loop, the node); the automatic maps every
        `controller_update_samples` samples inside `step` collect their flags into the same frame status.
        """
        projected, rejected = self._update_law()
        self._status = self._compose(projected, rejected)
        return self.status

    def _update_law(self) -> tuple[int, int]:
        """The checks and the map θ_p → θ̄_c; returns the adaptive law's (projected, rejected) counts."""
        p = self._params
        est = self._estimator
        self._flush()
        if p.adaptive:
            cur = est.status
            last = self._last_counts
            rejected_now = cur.rejected_samples > last[1]
            projected_now = cur.projected_samples > last[0]
            self._total_counts = (self._total_counts[0] + max(0, cur.projected_samples - last[0]),
                                  self._total_counts[1] + max(0, cur.rejected_samples - last[1]))
            self._last_counts = (cur.projected_samples, cur.rejected_samples)
            info = est.information
            weight = np.sqrt(np.asarray(est.params.normalization, dtype=float))
            normalised_trace = float(np.trace(weight[:, None] * info * weight[None, :]))
            # φφᵀ/m² has normalised trace < 1 by (D.6), so R's stays below 1/κ_f: far above ⇒ blow-up
            stiffness = self._stiffness(info)
            change = self._relative_rate(est.theta)
            if not math.isfinite(normalised_trace) or normalised_trace > 10.0 / p.forgetting_factor:
                est.reset(theta0=self._gains.theta_p)
                self._last_counts = (0, 0)  # a restart zeroes the adaptive law's counts
                self._rejected_updates += 1
                self._flag("error", f"adaptive law blew up (normalised trace of R = {normalised_trace:.3g}): "
                                    "restarted from the parameters in use")
            elif stiffness > STABILITY_MARGIN * RK4_STABILITY_LIMIT:
                # θ̇ = −Γ(Rθ + Q) is stiff: λ_max(ΓR)·T_s beyond the integrator's stability bound
                est.reset(theta0=self._gains.theta_p)
                self._last_counts = (0, 0)  # a restart zeroes the adaptive law's counts
                self._rejected_updates += 1
                self._flag("error", f"adaptive law at its numerical stability limit (λ_max(ΓR)·T_s = "
                                    f"{stiffness:.3g} > {STABILITY_MARGIN * RK4_STABILITY_LIMIT:.3g}, §6.4.2): "
                                    "restarted from the parameters in use; reduce Γ or raise α_0")
            elif change > p.max_estimate_rate:
                est.reset(theta0=self._gains.theta_p)
                self._last_counts = (0, 0)  # a restart zeroes the adaptive law's counts
                self._rejected_updates += 1
                self._flag("error", f"estimates diverging ({change:.3g}/s relative change > "
                                    f"max_estimate_rate {p.max_estimate_rate:g}/s): adaptive law restarted from "
                                    "the parameters in use, control law keeps its last good parameters")
            else:
                if rejected_now:
                    self._rejected_updates += 1
                    self._flag("error", f"adaptive law numerically unstable ({cur.reason}); "
                                        "control law keeps its last good parameters")
                elif projected_now:
                    self._rejected_updates += 1
                    self._flag("warn", f"estimate projected to its bounds ({cur.reason}); "
                                       "control law keeps its last good parameters")
                else:
                    gains = self._map(est.theta)
                    if isinstance(gains, str):
                        self._rejected_updates += 1
                        self._flag("error", f"θ_p → θ̄_c refused, last good law kept: {gains}")
                    else:
                        self._gains = gains
                        self._updates += 1
                        self._k_mapped = self._k
            return self._total_counts
        return 0, 0

    def _stiffness(self, info: FloatArray) -> float:
        """λ_max(Γ R)·T_s of the adaptive law's θ-dynamics (D.5); inf when R is not finite."""
        if not np.all(np.isfinite(info)):
            return math.inf
        lam = np.linalg.eigvals(self._estimator.gain @ info)
        return float(np.max(np.abs(lam))) / self.sample_rate_hz

    def _relative_rate(self, theta: FloatArray) -> float:
        """max_i |θ_i − θ_i,in use| / |θ_i,in use| per second since the last accepted map."""
        dt = max(self._k - self._k_mapped, 1) / self.sample_rate_hz
        ref = self._gains.theta_p
        scale = np.maximum(np.abs(ref), 1e-300)
        return float(np.max(np.abs(theta - ref) / scale)) / dt

    # -- status bookkeeping -----------------------------------------------------------------------
    def _flag(self, level: str, reason: str) -> None:
        self._pending.append((level, reason))
        if STATUS_LEVELS.index(level) >= STATUS_LEVELS.index(self._status.level):
            self._status = replace(self._status, level=level, reason=reason)  # visible at once

    def _compose(self, projected: int, rejected: int) -> MracStatus:
        level, reason = "ok", ""
        for lvl, why in self._pending:
            if STATUS_LEVELS.index(lvl) >= STATUS_LEVELS.index(level):
                level, reason = lvl, why
        self._pending = []
        return replace(
            MracStatus(level, reason),
            updates=self._updates,
            rejected_updates=self._rejected_updates,
            projected_samples=projected,
            rejected_samples=rejected,
        )
