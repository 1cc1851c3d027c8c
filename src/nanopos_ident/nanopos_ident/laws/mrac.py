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
from numba import njit
from numpy.typing import ArrayLike, NDArray

from nanopos_control.laws.model_reference import (
    PLANT_ORDER,
    ModelReferenceDesign,
    ModelReferenceMap,
    butterworth_polynomial,
)
from nanopos_ident.laws.integral_adaptive import IntegralAdaptiveLaw, IntegralAdaptiveParams, cov_diag, ial_step
from nanopos_ident.laws.prefilters import Chapter6PrefilterParams, signal_chain_filter, ss_step
from nanopos_ident.laws.projection import (
    CODE_COVARIANCE_FROZEN,
    CODE_LOWER,
    CODE_NONFINITE,
    CODE_UPPER,
    ParameterBounds,
    describe_code,
    project_step,
)
from nanopos_ident.laws.regressor import (
    MICROMETRE,
    EstimateTrace,
    EstimatorBookkeeping,
    RegressorFilter,
    gain_matrix_to_si,
)
from nanopos_plant.compiled import LAW_SIGNATURE, W_R, CompiledForm, w_index
from nanopos_plant.models.samples import ReferenceSample, StageSample

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
TWO_PI = 2.0 * math.pi
STATUS_LEVELS = ("ok", "warn", "error")
# The integral adaptive law integrates θ̇ = −Γ(Rθ + Q) with classical RK4, stable on the negative
# real axis for λ·T_s < 2.785; R grows with the excitation, so λ_max(ΓR) can cross it (§6.4.2:
# "depending on the selected numerical integration scheme and step size, the adaptive law can
# become unstable"). The MRAC acts at 90 % of the bound.
RK4_STABILITY_LIMIT = 2.785
STABILITY_MARGIN = 0.9


REASON_REGRESSOR = "non-finite regressor: pre-filter states reset, samples skipped"


# The status reasons, shared by the Python step and the compiled form's store() (same words on both paths).
def _reason_nonfinite_input(r: float, y: float, u_last: float) -> str:
    return f"non-finite input (r={r}, y={y}): command held at {u_last:.6g} V"


def _reason_diverged(u: float, limit: float) -> str:
    return (f"control signal diverged (u = {u:.3g} V, limit {limit:g} V): "
            "command held, law and adaptive law restarted from theta0")


def _reason_blew_up(normalised_trace: float) -> str:
    return (f"adaptive law blew up (normalised trace of R = {normalised_trace:.3g}): "
            "restarted from the parameters in use")


def _reason_stiff(stiffness: float) -> str:
    return (f"adaptive law at its numerical stability limit (λ_max(ΓR)·T_s = "
            f"{stiffness:.3g} > {STABILITY_MARGIN * RK4_STABILITY_LIMIT:.3g}, §6.4.2): "
            "restarted from the parameters in use; reduce Γ or raise α_0")


def _reason_rate(change: float, limit: float) -> str:
    return (f"estimates diverging ({change:.3g}/s relative change > "
            f"max_estimate_rate {limit:g}/s): adaptive law restarted from "
            "the parameters in use, control law keeps its last good parameters")


def _reason_rejected(estimator_reason: str) -> str:
    return f"adaptive law numerically unstable ({estimator_reason}); control law keeps its last good parameters"


def _reason_projected(estimator_reason: str) -> str:
    return f"estimate projected to its bounds ({estimator_reason}); control law keeps its last good parameters"


def _reason_map_refused(why: str) -> str:
    return f"θ_p → θ̄_c refused, last good law kept: {why}"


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
            self._flag("error", _reason_nonfinite_input(r, y, self._u_last))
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

    def compiled_form(self, samples: int, tracking: Any = None) -> CompiledForm:
        """The compiled face of `step` (nanopos_plant.compiled, role "law"): `mrac_step` on a copy of
        every state (filter bank, gains, frame buffer, regressor filters, adaptive law, counters);
        `store()` writes them back, with the frame's status events, so that `theta_p`, `status`,
        `controller_theta_p`, `design`, `estimator` and `last_trace` read what the Python step gives.

        There is always one: every state of the law is reproduced. `samples` is not needed (the
        form keeps the latest event per status level and the trace of the latest adaptive-law
        block, whatever the frame length). `tracking`: a TrackingTally to update per sample too
        (`mrac_tracking_step`, the MRAC node's TrackingPort)."""
        return _build_compiled_form(self, tracking)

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
        self._flag("error", _reason_diverged(u, self._params.command_limit_v))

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
            self._flag("error", REASON_REGRESSOR)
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
                self._flag("error", _reason_blew_up(normalised_trace))
            elif stiffness > STABILITY_MARGIN * RK4_STABILITY_LIMIT:
                # θ̇ = −Γ(Rθ + Q) is stiff: λ_max(ΓR)·T_s beyond the integrator's stability bound
                est.reset(theta0=self._gains.theta_p)
                self._last_counts = (0, 0)  # a restart zeroes the adaptive law's counts
                self._rejected_updates += 1
                self._flag("error", _reason_stiff(stiffness))
            elif change > p.max_estimate_rate:
                est.reset(theta0=self._gains.theta_p)
                self._last_counts = (0, 0)  # a restart zeroes the adaptive law's counts
                self._rejected_updates += 1
                self._flag("error", _reason_rate(change, p.max_estimate_rate))
            else:
                if rejected_now:
                    self._rejected_updates += 1
                    self._flag("error", _reason_rejected(cur.reason))
                elif projected_now:
                    self._rejected_updates += 1
                    self._flag("warn", _reason_projected(cur.reason))
                else:
                    gains = self._map(est.theta)
                    if isinstance(gains, str):
                        self._rejected_updates += 1
                        self._flag("error", _reason_map_refused(gains))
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


# ------------------------------------------------------------------------------------------------
# The compiled form (nanopos_plant.compiled, role "law"): `step` above run sample by sample in numba
# ------------------------------------------------------------------------------------------------
# Everything lives in one float64 array `data` and one int64 array `index`. Scalars sit at fixed
# slots (D_*, I_*); the arrays (filter bank, gains, map pieces, adaptive-law state, regressor
# filters, the frame buffer, scratch) are regions of `data` whose offsets are stored in index[R_*].
# The adaptive law and the regressor filters run the same njit kernels as the Python path
# (ial_step, cov_diag, ss_step on the same frame buffer), so those numbers are bit-identical; the
# control law's dot products (summed in order, not by BLAS) and the (E.6) solve (LU written out,
# not LAPACK) may differ from numpy's in the last bits.
#
# Status reasons cannot be formatted in numba: the step records, per level (warn, error), the kind
# and the numbers of the latest event, and store() replays them through `_flag` in their order. The
# frame status (latest event of the worst level, see `_flag`/`_compose`) is thereby the same.

# index slots
I_COL_R, I_COL_Y, I_ADAPTIVE, I_N_UPDATE, I_K, I_K_MAPPED, I_N_BUF, I_CAP = range(8)
I_UPDATES, I_REJ_UPDATES, I_LAST_PROJ, I_LAST_REJ, I_TOTAL_PROJ, I_TOTAL_REJ = range(8, 14)
I_HAS_PREV, I_E_PROJ, I_E_REJ, I_E_FROZEN, I_E_SEEN, I_E_LAST_CODE, I_E_LAST_FLAG = range(14, 21)
I_LINEAR, I_NOMINAL_OK, I_GAINS_CHANGED, I_TRACE_LEN, I_EVENTS = range(21, 26)
I_EV = 26  # two event slots (warn, error) × (kind, order, int payload): 26..31
I_TALLY_SAMPLES, I_TALLY_NONFINITE = 32, 33
I_NU, I_NY, I_NB, I_NM, I_NTH = 34, 35, 36, 37, 38  # orders: u filter, y filter, bank, (E.6) size, θ_1
I_REG = 39
# data slots
D_U_LAST, D_LIMIT, D_FS, D_DT, D_KAPPA, D_TRACE_LIMIT, D_STIFF_LIMIT, D_MAX_RATE = range(8)
D_KM, D_F4, D_W3, D_W, D_W2, D_W_Y, D_C0, D_DEN, D_TH3 = range(8, 17)
D_NOM_W_Y, D_NOM_C0, D_NOM_DEN, D_NOM_TH3 = range(17, 21)
D_EV = 21  # two event slots × 3 numbers: 21..26
D_TALLY_SUM, D_TALLY_RMAX, D_CD_INT, D_DD_V = 27, 28, 29, 30
D_NEW_W_Y, D_NEW_C0, D_NEW_DEN, D_NEW_TH3 = 31, 32, 33, 34
D_HEAD = 35
# data regions, in this order; the offset of region j is index[I_REG + j]
_DATA_REGIONS = (
    "ad", "bd", "cd", "dd", "x", "xn", "thp", "wx", "th1", "th2",
    "nom_thp", "nom_wx", "nom_th1", "nom_th2", "theta0", "new_thp", "new_wx", "new_th1", "new_th2",
    "s0", "s1", "s2", "p0", "p1", "p2", "ms", "mp", "est_s", "est_prev", "gamma", "sqrt_gamma",
    "weight", "nw", "lower", "upper", "ua", "ub", "uc", "ud", "ux", "ya", "yb", "yc", "yd", "yx",
    "uin", "uout", "yin", "yout", "buf", "block", "tr_theta", "tr_cov", "row3", "m33",
)
(R_AD, R_BD, R_CD, R_DD, R_X, R_XN, R_THP, R_WX, R_TH1, R_TH2,
 R_NOM_THP, R_NOM_WX, R_NOM_TH1, R_NOM_TH2, R_THETA0, R_NEW_THP, R_NEW_WX, R_NEW_TH1, R_NEW_TH2,
 R_S0, R_S1, R_S2, R_P0, R_P1, R_P2, R_MS, R_MP, R_EST_S, R_EST_PREV, R_GAMMA, R_SQRT_GAMMA,
 R_WEIGHT, R_NW, R_LOWER, R_UPPER, R_UA, R_UB, R_UC, R_UD, R_UX, R_YA, R_YB, R_YC, R_YD, R_YX,
 R_UIN, R_UOUT, R_YIN, R_YOUT, R_BUF, R_BLOCK, R_TR_THETA, R_TR_COV, R_ROW3, R_M33) = (
    I_REG + j for j in range(len(_DATA_REGIONS)))
I_CODES_OFF = I_REG + len(_DATA_REGIONS)  # index offset of the last block's codes (cap entries)
I_HEAD = I_CODES_OFF + 1
# event kinds (level: EV_PROJECTED is "warn", every other one "error")
(EV_NONE, EV_NONFINITE_INPUT, EV_DIVERGED, EV_REGRESSOR, EV_BLEW_UP, EV_STIFF, EV_RATE, EV_REJECTED,
 EV_PROJECTED, EV_MAP_REFUSED) = range(10)
_N_EST = 17  # integral_adaptive's state: θ(3), R(9), Q(3), S, W


@njit(cache=True)
def _region(data: FloatArray, index: IntArray, slot: int, size: int) -> FloatArray:
    """View of `size` entries of the data region whose offset index[slot] holds."""
    start = index[slot]
    return data[start:start + size]


@njit(cache=True)
def _event(data: FloatArray, index: IntArray, kind: int, f0: float, f1: float, f2: float, payload: int) -> None:
    """Record the latest event of its level (store() turns it into the reason `_flag` gets)."""
    slot = 0 if kind == EV_PROJECTED else 1
    index[I_EVENTS] += 1
    index[I_EV + 3 * slot] = kind
    index[I_EV + 3 * slot + 1] = index[I_EVENTS]
    index[I_EV + 3 * slot + 2] = payload
    data[D_EV + 3 * slot] = f0
    data[D_EV + 3 * slot + 1] = f1
    data[D_EV + 3 * slot + 2] = f2


@njit(cache=True)
def _estimator_reset(data: FloatArray, index: IntArray, theta_slot: int) -> None:
    """IntegralAdaptiveLaw.reset(theta0=θ of the region at theta_slot): state, inputs and counts."""
    s = _region(data, index, R_EST_S, _N_EST)
    th = _region(data, index, theta_slot, 3)
    t0, t1, t2 = th[0], th[1], th[2]  # th may be a part of s's neighbours: read first
    s[:] = 0.0
    s[0], s[1], s[2] = t0, t1, t2
    project_step(s[0:3], _region(data, index, R_LOWER, 3), _region(data, index, R_UPPER, 3))
    index[I_HAS_PREV] = 0
    index[I_E_PROJ] = index[I_E_REJ] = index[I_E_FROZEN] = index[I_E_SEEN] = 0
    index[I_E_LAST_CODE] = index[I_E_LAST_FLAG] = 0


@njit(cache=True)
def _regressor_reset(data: FloatArray, index: IntArray) -> None:
    _region(data, index, R_UX, index[I_NU])[:] = 0.0
    _region(data, index, R_YX, index[I_NY])[:] = 0.0


@njit(cache=True)
def _flush_block(data: FloatArray, index: IntArray) -> None:
    """ModelReferenceAdaptiveControl._flush: the buffered (u, y) through the regressor filters
    (RegressorFilter.batch) and the adaptive law (IntegralAdaptiveLaw.batch, (D.5)–(D.6))."""
    n = index[I_N_BUF]
    index[I_N_BUF] = 0
    if n == 0:
        return
    nu, ny = index[I_NU], index[I_NY]
    ua = _region(data, index, R_UA, nu * nu).reshape((nu, nu))
    ub = _region(data, index, R_UB, nu).reshape((nu, 1))
    uc = _region(data, index, R_UC, nu).reshape((1, nu))
    ud = _region(data, index, R_UD, 1).reshape((1, 1))
    ux = _region(data, index, R_UX, nu)
    ya = _region(data, index, R_YA, ny * ny).reshape((ny, ny))
    yb = _region(data, index, R_YB, ny).reshape((ny, 1))
    yc = _region(data, index, R_YC, 3 * ny).reshape((3, ny))
    yd = _region(data, index, R_YD, 3).reshape((3, 1))
    yx = _region(data, index, R_YX, ny)
    uin = _region(data, index, R_UIN, 1)
    uout = _region(data, index, R_UOUT, 1)
    yin = _region(data, index, R_YIN, 1)
    yout = _region(data, index, R_YOUT, 3)
    cap = index[I_CAP]
    buf = _region(data, index, R_BUF, 2 * cap)
    block = _region(data, index, R_BLOCK, 4 * cap).reshape((cap, 4))
    finite = True
    for k in range(n):
        uin[0] = buf[2 * k]
        yin[0] = buf[2 * k + 1]
        ss_step(ua, ub, uc, ud, ux, uin, uout)  # W_r W_a W_p u (ZOH)
        ss_step(ya, yb, yc, yd, yx, yin, yout)  # [s² W_p, s W_p, W_p] y_m (FOH)
        block[k, 0] = uout[0]
        block[k, 1] = -yout[1]
        block[k, 2] = -yout[2]
        block[k, 3] = yout[0]  # φ = [W_r W_a W_p u, −s W_p y_m, −W_p y_m], z = s² W_p y_m (§5.3.1)
        for j in range(4):
            if not np.isfinite(block[k, j]):
                finite = False
    if not finite:
        _regressor_reset(data, index)
        _event(data, index, EV_REGRESSOR, 0.0, 0.0, 0.0, 0)
        return
    s = _region(data, index, R_EST_S, _N_EST)
    prev = _region(data, index, R_EST_PREV, 4)
    gamma = _region(data, index, R_GAMMA, 3)
    nw = _region(data, index, R_NW, 3)
    lower = _region(data, index, R_LOWER, 3)
    upper = _region(data, index, R_UPPER, 3)
    tr_theta = _region(data, index, R_TR_THETA, 3 * cap).reshape((cap, 3))
    tr_cov = _region(data, index, R_TR_COV, 3 * cap).reshape((cap, 3))
    row3 = _region(data, index, R_ROW3, 3)
    codes = index[index[I_CODES_OFF]:index[I_CODES_OFF] + cap]
    dt, kappa, linear = data[D_DT], data[D_KAPPA], index[I_LINEAR] != 0
    for k in range(n):  # ial_run, the batch kernel of the Python path
        code = 0
        if index[I_HAS_PREV] != 0:
            code = ial_step(s, prev, block[k], dt, kappa, gamma, nw, lower, upper, linear)
        prev[:] = block[k]
        index[I_HAS_PREV] = 1
        codes[k] = code
        for j in range(3):
            tr_theta[k, j] = s[j]
        cov_diag(s, dt, row3)
        for j in range(3):
            tr_cov[k, j] = row3[j]
    # RecursiveEstimator._record (status_from_codes's counts)
    for k in range(n):
        c = codes[k]
        if c & CODE_NONFINITE:
            index[I_E_REJ] += 1
        if c & (7 * CODE_LOWER | 7 * CODE_UPPER):
            index[I_E_PROJ] += 1
        if c & CODE_COVARIANCE_FROZEN:
            index[I_E_FROZEN] += 1
        if c & ~CODE_COVARIANCE_FROZEN:
            index[I_E_LAST_FLAG] = c
    index[I_E_SEEN] += n
    index[I_E_LAST_CODE] = codes[n - 1]
    index[I_TRACE_LEN] = n


@njit(cache=True)
def _solve_in_place(a: FloatArray, b: FloatArray) -> bool:
    """x = a⁻¹ b into b by LU with partial pivoting (what LAPACK's dgesv behind np.linalg.solve does),
    `a` overwritten; False for an exactly zero pivot (numpy's "Singular matrix"). Written out: no
    allocation per map, and numba's LAPACK binding alone takes ~20 s to compile."""
    n = a.shape[0]
    for k in range(n):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        if big == 0.0:
            return False
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
            b[k], b[p] = b[p], b[k]
        for i in range(k + 1, n):
            f = a[i, k] / a[k, k]
            for j in range(k + 1, n):
                a[i, j] -= f * a[k, j]
            b[i] -= f * b[k]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= a[i, j] * b[j]
        b[i] = acc / a[i, i]
    return True


@njit(cache=True)
def _map_gains(data: FloatArray, index: IntArray, theta_slot: int) -> bool:
    """`_map`: θ_p → θ → θ̄_c (E.5)–(E.6) folded into the bank, into the new_* regions; False when
    it fails (store() asks `_map` for the reason: the same function gives the same words)."""
    nb, nm, n = index[I_NB], index[I_NM], index[I_NTH]
    th = _region(data, index, theta_slot, 3)
    b0, a1, a0 = th[0], th[1], th[2]
    if not (np.isfinite(b0) and np.isfinite(a1) and np.isfinite(a0)):
        return False
    k_p = b0 * data[D_F4] / data[D_W3]  # b_0 ω_c⁴ / ω^7 in s' (ModelReferenceMap.design)
    if not (np.isfinite(k_p) and k_p != 0.0):
        return False
    a1s, a0s = a1 / data[D_W], a0 / data[D_W2]
    ms = _region(data, index, R_MS, nm * nm)
    mp = _region(data, index, R_MP, nm)
    s0, s1, s2 = (_region(data, index, R_S0, nm * nm), _region(data, index, R_S1, nm * nm),
                  _region(data, index, R_S2, nm * nm))
    p0, p1, p2 = _region(data, index, R_P0, nm), _region(data, index, R_P1, nm), _region(data, index, R_P2, nm)
    for i in range(nm * nm):
        ms[i] = s0[i] + a1s * s1[i] + a0s * s2[i]  # S of (E.6), affine in (a_1, a_0)
    for i in range(nm):
        mp[i] = p0[i] + a1s * p1[i] + a0s * p2[i]
    if not _solve_in_place(ms.reshape((nm, nm)), mp):  # (E.6)
        return False  # singular S (never for Z_p = 1, see ModelReferenceMap)
    tc = mp
    for i in range(nm):
        if not np.isfinite(tc[i]):
            return False
    th1 = _region(data, index, R_NEW_TH1, n)
    th2 = _region(data, index, R_NEW_TH2, n)
    for i in range(n):
        th1[i] = tc[i]
        th2[i] = tc[n + i] / k_p
    th3 = tc[2 * n] / k_p
    c0 = data[D_KM] / k_p  # (E.5)
    cd = _region(data, index, R_CD, nb * nb).reshape((nb, nb))
    dd = _region(data, index, R_DD, nb * 2).reshape((nb, 2))
    wx = _region(data, index, R_NEW_WX, nb)
    ok = np.isfinite(c0)
    for j in range(nb):
        acc1 = 0.0
        acc2 = 0.0
        for i in range(n):
            acc1 += th1[i] * cd[i, j]
            acc2 += th2[i] * cd[n + i, j]
        wx[j] = acc1 + acc2
        ok = ok and np.isfinite(wx[j])
    y1 = 0.0
    y2 = 0.0
    v1 = 0.0
    v2 = 0.0
    for i in range(n):
        y1 += th1[i] * dd[i, 1]
        y2 += th2[i] * dd[n + i, 1]
        v1 += th1[i] * dd[i, 0]
        v2 += th2[i] * dd[n + i, 0]
    w_y = y1 + y2 + th3
    den = 1.0 - v1 - v2  # algebraic loop through α/Λ's direct term
    if not (ok and np.isfinite(w_y) and np.isfinite(den)) or abs(den) < 1e-6:
        return False
    thp = _region(data, index, R_NEW_THP, 3)
    thp[0], thp[1], thp[2] = b0, a1, a0
    data[D_NEW_W_Y], data[D_NEW_C0], data[D_NEW_DEN], data[D_NEW_TH3] = w_y, c0, den, th3
    return True


@njit(cache=True)
def _use_gains(data: FloatArray, index: IntArray, prefix: int) -> None:
    """Make the gains of the new_* (prefix 0) or nom_* (prefix 1) regions the ones in use."""
    nb, n = index[I_NB], index[I_NTH]
    if prefix == 0:
        thp, wx, th1, th2 = R_NEW_THP, R_NEW_WX, R_NEW_TH1, R_NEW_TH2
        w_y, c0, den, th3 = data[D_NEW_W_Y], data[D_NEW_C0], data[D_NEW_DEN], data[D_NEW_TH3]
    else:
        thp, wx, th1, th2 = R_NOM_THP, R_NOM_WX, R_NOM_TH1, R_NOM_TH2
        w_y, c0, den, th3 = data[D_NOM_W_Y], data[D_NOM_C0], data[D_NOM_DEN], data[D_NOM_TH3]
    _region(data, index, R_THP, 3)[:] = _region(data, index, thp, 3)
    _region(data, index, R_WX, nb)[:] = _region(data, index, wx, nb)
    _region(data, index, R_TH1, n)[:] = _region(data, index, th1, n)
    _region(data, index, R_TH2, n)[:] = _region(data, index, th2, n)
    data[D_W_Y], data[D_C0], data[D_DEN], data[D_TH3] = w_y, c0, den, th3
    index[I_GAINS_CHANGED] = 1


@njit(cache=True)
def _restart_estimator(data: FloatArray, index: IntArray) -> None:
    """est.reset(theta0=the θ_p in use); the adaptive law's counts restart at zero."""
    _estimator_reset(data, index, R_THP)
    index[I_LAST_PROJ] = index[I_LAST_REJ] = 0
    index[I_REJ_UPDATES] += 1


@njit(cache=True)
def _update_law(data: FloatArray, index: IntArray) -> None:
    """`_update_law`: flush, the checks on the adaptive law, and the map θ_p → θ̄_c (E.5)–(E.6)."""
    _flush_block(data, index)
    if index[I_ADAPTIVE] == 0:
        return
    n_proj, n_rej = index[I_E_PROJ], index[I_E_REJ]
    rejected_now = n_rej > index[I_LAST_REJ]
    projected_now = n_proj > index[I_LAST_PROJ]
    index[I_TOTAL_PROJ] += max(0, n_proj - index[I_LAST_PROJ])
    index[I_TOTAL_REJ] += max(0, n_rej - index[I_LAST_REJ])
    index[I_LAST_PROJ], index[I_LAST_REJ] = n_proj, n_rej
    s = _region(data, index, R_EST_S, _N_EST)
    weight = _region(data, index, R_WEIGHT, 3)
    trace = 0.0
    for i in range(3):
        trace += weight[i] * s[3 + 4 * i] * weight[i]  # diag of weight R weight, R = s[3:12] (D.6)
    # λ_max(ΓR)·T_s; ΓR is similar to the symmetric Γ^½ R Γ^½ (R is symmetric to the bit)
    finite = True
    for i in range(9):
        finite = finite and np.isfinite(s[3 + i])
    stiffness = np.inf
    if finite:
        m33 = _region(data, index, R_M33, 9).reshape((3, 3))
        sg = _region(data, index, R_SQRT_GAMMA, 3)
        for i in range(3):
            for j in range(3):
                m33[i, j] = sg[i] * s[3 + 3 * i + j] * sg[j]
        lam = np.linalg.eigvalsh(m33)
        stiffness = max(abs(lam[0]), abs(lam[1]), abs(lam[2])) / data[D_FS]
    thp = _region(data, index, R_THP, 3)
    dt = max(index[I_K] - index[I_K_MAPPED], 1) / data[D_FS]
    largest = -np.inf  # np.max of `_relative_rate`: NaN if any entry is NaN
    for i in range(3):
        rel = abs(s[i] - thp[i]) / max(abs(thp[i]), 1e-300)
        if np.isnan(rel) or rel > largest:
            largest = rel
        if np.isnan(largest):
            break
    change = largest / dt
    if not np.isfinite(trace) or trace > data[D_TRACE_LIMIT]:
        _restart_estimator(data, index)
        _event(data, index, EV_BLEW_UP, trace, 0.0, 0.0, 0)
    elif stiffness > data[D_STIFF_LIMIT]:
        _restart_estimator(data, index)
        _event(data, index, EV_STIFF, stiffness, 0.0, 0.0, 0)
    elif change > data[D_MAX_RATE]:
        _restart_estimator(data, index)
        _event(data, index, EV_RATE, change, 0.0, 0.0, 0)
    elif rejected_now:
        index[I_REJ_UPDATES] += 1
        _event(data, index, EV_REJECTED, 0.0, 0.0, 0.0, index[I_E_LAST_FLAG])
    elif projected_now:
        index[I_REJ_UPDATES] += 1
        _event(data, index, EV_PROJECTED, 0.0, 0.0, 0.0, index[I_E_LAST_FLAG])
    elif _map_gains(data, index, R_EST_S):
        _use_gains(data, index, 0)
        index[I_UPDATES] += 1
        index[I_K_MAPPED] = index[I_K]
    else:
        index[I_REJ_UPDATES] += 1
        _event(data, index, EV_MAP_REFUSED, s[0], s[1], s[2], 0)


@njit(cache=True)
def _mrac_sample(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """`ModelReferenceAdaptiveControl.step` on w = LAW_INPUTS: control law (E.1), buffer, updates."""
    r = w[index[I_COL_R]]
    y = w[index[I_COL_Y]]
    if not (np.isfinite(r) and np.isfinite(y)):
        _event(data, index, EV_NONFINITE_INPUT, r, y, data[D_U_LAST], 0)
        return data[D_U_LAST]
    nb = index[I_NB]
    x = _region(data, index, R_X, nb)
    wx = _region(data, index, R_WX, nb)
    cd = _region(data, index, R_CD, nb * nb)
    acc = 0.0
    out = 0.0
    for j in range(nb):
        acc += wx[j] * x[j]
        out += cd[(nb - 1) * nb + j] * x[j]
    v = (acc + data[D_W_Y] * y + data[D_C0] * r) / data[D_DEN]  # (E.1)
    u = out + data[D_DD_V] * v  # u = (1/s) v (§6.4.1)
    if not (np.isfinite(v) and np.isfinite(u) and abs(u) <= data[D_LIMIT]):
        # `_recover`: nominal law, bank restarted holding the command, adaptive law from theta0
        if index[I_NOMINAL_OK] != 0:
            _use_gains(data, index, 1)
        x[:] = 0.0
        x[nb - 1] = data[D_U_LAST] / data[D_CD_INT]
        index[I_N_BUF] = 0
        _regressor_reset(data, index)
        _estimator_reset(data, index, R_THETA0)
        _event(data, index, EV_DIVERGED, u, 0.0, 0.0, 0)
        return data[D_U_LAST]
    ad = _region(data, index, R_AD, nb * nb)
    bd = _region(data, index, R_BD, nb * 2)
    xn = _region(data, index, R_XN, nb)
    for i in range(nb):
        acc = 0.0
        for j in range(nb):
            acc += ad[i * nb + j] * x[j]
        xn[i] = acc + bd[2 * i] * v + bd[2 * i + 1] * y
    x[:] = xn
    data[D_U_LAST] = u
    if index[I_ADAPTIVE] != 0:
        nbuf = index[I_N_BUF]
        buf = _region(data, index, R_BUF, 2 * index[I_CAP])
        buf[2 * nbuf] = u
        buf[2 * nbuf + 1] = y
        index[I_N_BUF] = nbuf + 1
        if nbuf + 1 == index[I_CAP]:
            _flush_block(data, index)
    index[I_K] += 1
    n_update = index[I_N_UPDATE]
    if n_update != 0 and index[I_K] % n_update == 0:
        _update_law(data, index)
    return u


@njit(LAW_SIGNATURE, cache=True)
def mrac_step(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """The compiled form's step: u_a,k of the MRAC (`ModelReferenceAdaptiveControl.compiled_form`)."""
    return _mrac_sample(data, index, w)


@njit(LAW_SIGNATURE, cache=True)
def mrac_tracking_step(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """`mrac_step` and the tracking tally of TrackingPort (r − y of every sample, the node's status)."""
    u = _mrac_sample(data, index, w)
    r = w[index[I_COL_R]]
    e = r - w[index[I_COL_Y]]
    if np.isfinite(e):
        data[D_TALLY_SUM] += e * e
        if abs(r) > data[D_TALLY_RMAX]:
            data[D_TALLY_RMAX] = abs(r)
    else:
        index[I_TALLY_NONFINITE] += 1
    index[I_TALLY_SAMPLES] += 1
    return u



def _build_compiled_form(law: ModelReferenceAdaptiveControl, tally: Any) -> CompiledForm:
    """data/index of the compiled step from the law's present state, and the store() that writes back."""
    p = law.params
    est = law.estimator
    reg = law.regressor
    nb, n = law._ad.shape[0], law.order
    mapping = law.mapping
    (s0, s1, s2), (p0, p1, p2) = mapping.sylvester_terms
    nm = int(s0.shape[0])
    w = mapping.frequency_scale
    uf, yf = reg.input_filter, reg.output_filter
    nu, ny = int(uf.a.shape[0]), int(yf.a.shape[0])
    if uf.b.shape[1] != 1 or uf.c.shape[0] != 1 or yf.b.shape[1] != 1 or yf.c.shape[0] != 3:
        raise ValueError("the MRAC regressor filters must be SISO (u) and 1-in/3-out (y)")
    cap = int(law._buf.shape[0])
    g = law._gains
    nominal = law._map(np.asarray(p.theta0, dtype=float))
    nom = nominal if not isinstance(nominal, str) else g
    gamma_arr, nw_arr = est.gain_arrays
    gamma = np.asarray(gamma_arr, dtype=float)
    nw = np.asarray(nw_arr, dtype=float)
    kept = est.bookkeeping()
    lower, upper = est.bounds_arrays

    def gains_parts(gg: _Gains) -> list[FloatArray]:
        return [gg.theta_p, gg.w_x, gg.design.theta1, gg.design.theta2]

    regions: dict[str, Any] = {
        "ad": law._ad, "bd": law._bd, "cd": law._cd, "dd": law._dd, "x": law._x, "xn": np.zeros(nb),
        **dict(zip(("thp", "wx", "th1", "th2"), gains_parts(g), strict=True)),
        **dict(zip(("nom_thp", "nom_wx", "nom_th1", "nom_th2"), gains_parts(nom), strict=True)),
        "theta0": np.asarray(p.theta0, dtype=float),
        "new_thp": np.zeros(3), "new_wx": np.zeros(nb), "new_th1": np.zeros(n), "new_th2": np.zeros(n),
        "s0": s0, "s1": s1, "s2": s2, "p0": p0, "p1": p1, "p2": p2, "ms": np.zeros(nm * nm), "mp": np.zeros(nm),
        "est_s": est.state, "est_prev": kept.previous_inputs, "gamma": gamma, "sqrt_gamma": np.sqrt(gamma),
        "weight": np.sqrt(np.asarray(est.params.normalization, dtype=float)), "nw": nw,
        "lower": lower, "upper": upper,
        "ua": uf.a, "ub": uf.b, "uc": uf.c, "ud": uf.d, "ux": uf.state,
        "ya": yf.a, "yb": yf.b, "yc": yf.c, "yd": yf.d, "yx": yf.state,
        "uin": np.zeros(1), "uout": np.zeros(1), "yin": np.zeros(1), "yout": np.zeros(3),
        "buf": law._buf, "block": np.zeros(4 * cap), "tr_theta": np.zeros(3 * cap), "tr_cov": np.zeros(3 * cap),
        "row3": np.zeros(3), "m33": np.zeros(9),
    }
    parts = [np.zeros(D_HEAD)]
    offsets = []
    at = D_HEAD
    for name in _DATA_REGIONS:
        arr = np.ascontiguousarray(regions[name], dtype=np.float64).ravel()
        offsets.append(at)
        parts.append(arr)
        at += arr.size
    data = np.concatenate(parts)
    index = np.zeros(I_HEAD + cap, dtype=np.int64)
    index[I_REG:I_REG + len(_DATA_REGIONS)] = offsets
    index[I_CODES_OFF] = I_HEAD
    index[I_COL_R], index[I_COL_Y] = W_R, w_index("displacement")
    index[I_ADAPTIVE] = int(p.adaptive)
    index[I_N_UPDATE] = int(p.controller_update_samples)
    index[I_K], index[I_K_MAPPED], index[I_N_BUF], index[I_CAP] = law._k, law._k_mapped, law._n_buf, cap
    index[I_UPDATES], index[I_REJ_UPDATES] = law._updates, law._rejected_updates
    index[I_LAST_PROJ], index[I_LAST_REJ] = law._last_counts
    index[I_TOTAL_PROJ], index[I_TOTAL_REJ] = law._total_counts
    index[I_HAS_PREV] = int(kept.has_previous)
    index[I_E_PROJ], index[I_E_REJ], index[I_E_FROZEN] = kept.projected, kept.rejected, kept.frozen
    index[I_E_SEEN], index[I_E_LAST_CODE], index[I_E_LAST_FLAG] = kept.codes_seen, kept.last_code, kept.last_flag
    index[I_LINEAR] = int(est.linear_hold)
    index[I_NOMINAL_OK] = int(not isinstance(nominal, str))
    index[I_TRACE_LEN] = -1
    index[I_NU], index[I_NY], index[I_NB], index[I_NM], index[I_NTH] = nu, ny, nb, nm, n
    data[D_U_LAST], data[D_LIMIT] = law._u_last, p.command_limit_v
    data[D_FS], data[D_DT], data[D_KAPPA] = law.sample_rate_hz, est.dt, est.params.forgetting_factor
    data[D_TRACE_LIMIT] = 10.0 / p.forgetting_factor  # the blow-up bound of `_update_law`
    data[D_STIFF_LIMIT] = STABILITY_MARGIN * RK4_STABILITY_LIMIT
    data[D_MAX_RATE] = p.max_estimate_rate
    data[D_KM] = mapping.k_m
    data[D_F4], data[D_W3] = (mapping.filter_cutoff / w) ** 4, w**3  # k_p = b_0 (ω_c/ω)⁴/ω³ (design)
    data[D_W], data[D_W2] = w, w**2
    data[D_W_Y], data[D_C0], data[D_DEN], data[D_TH3] = g.w_y, g.c0, g.den, g.design.theta3
    data[D_NOM_W_Y], data[D_NOM_C0], data[D_NOM_DEN], data[D_NOM_TH3] = nom.w_y, nom.c0, nom.den, nom.design.theta3
    data[D_CD_INT], data[D_DD_V] = law._cd[-1, -1], law._dd[-1, 0]
    if tally is not None:
        data[D_TALLY_SUM], data[D_TALLY_RMAX] = tally.sum_sq, tally.reference_max_m
        index[I_TALLY_SAMPLES], index[I_TALLY_NONFINITE] = tally.samples, tally.nonfinite

    def region(name: str) -> FloatArray:
        j = _DATA_REGIONS.index(name)
        start = offsets[j]
        return data[start:start + np.asarray(regions[name]).size]

    def store() -> None:
        law._x = region("x").copy()
        law._u_last = float(data[D_U_LAST])
        law._k, law._k_mapped, law._n_buf = int(index[I_K]), int(index[I_K_MAPPED]), int(index[I_N_BUF])
        law._buf[:] = region("buf").reshape(law._buf.shape)
        law._updates, law._rejected_updates = int(index[I_UPDATES]), int(index[I_REJ_UPDATES])
        law._last_counts = (int(index[I_LAST_PROJ]), int(index[I_LAST_REJ]))
        law._total_counts = (int(index[I_TOTAL_PROJ]), int(index[I_TOTAL_REJ]))
        if index[I_GAINS_CHANGED]:
            design = ModelReferenceDesign(
                frequency_scale=w, theta1=region("th1").copy(), theta2=region("th2").copy(),
                theta3=float(data[D_TH3]), c0=float(data[D_C0]), lambda_poly=mapping.lambda_poly,
                sylvester_condition=float("nan"),  # `_map` skips the condition number too
            )
            law._gains = _Gains(design, region("thp").copy(), region("wx").copy(), float(data[D_W_Y]),
                                float(data[D_C0]), float(data[D_DEN]))
            index[I_GAINS_CHANGED] = 0
        est.state = region("est_s").copy()
        est.restore_bookkeeping(EstimatorBookkeeping(
            region("est_prev").copy(), bool(index[I_HAS_PREV]), int(index[I_E_LAST_CODE]), int(index[I_E_LAST_FLAG]),
            int(index[I_E_SEEN]), int(index[I_E_PROJ]), int(index[I_E_REJ]), int(index[I_E_FROZEN])))
        uf.state[:] = region("ux")
        yf.state[:] = region("yx")
        m = int(index[I_TRACE_LEN])
        if m >= 0:
            law._trace = EstimateTrace(region("tr_theta").reshape(cap, 3)[:m].copy(),
                                       region("tr_cov").reshape(cap, 3)[:m].copy(),
                                       index[I_HEAD:I_HEAD + m].copy())
            index[I_TRACE_LEN] = -1
        slots = [slot for slot in (0, 1) if index[I_EV + 3 * slot] != EV_NONE]
        for slot in sorted(slots, key=lambda q: int(index[I_EV + 3 * q + 1])):
            kind = int(index[I_EV + 3 * slot])
            f0, f1, f2 = (float(v) for v in data[D_EV + 3 * slot:D_EV + 3 * slot + 3])
            law._flag("warn" if kind == EV_PROJECTED else "error",
                      _event_reason(law, kind, f0, f1, f2, int(index[I_EV + 3 * slot + 2])))
            index[I_EV + 3 * slot] = EV_NONE
        if tally is not None:
            tally.sum_sq, tally.reference_max_m = float(data[D_TALLY_SUM]), float(data[D_TALLY_RMAX])
            tally.samples, tally.nonfinite = int(index[I_TALLY_SAMPLES]), int(index[I_TALLY_NONFINITE])

    step = mrac_step if tally is None else mrac_tracking_step
    return CompiledForm(step, data, index, store, role="law")


def _event_reason(law: ModelReferenceAdaptiveControl, kind: int, f0: float, f1: float, f2: float,
                  payload: int) -> str:
    """The reason the Python path gives `_flag` for a compiled event (same helpers, same words)."""
    if kind == EV_NONFINITE_INPUT:
        return _reason_nonfinite_input(f0, f1, f2)
    if kind == EV_DIVERGED:
        return _reason_diverged(f0, law.params.command_limit_v)
    if kind == EV_REGRESSOR:
        return REASON_REGRESSOR
    if kind == EV_BLEW_UP:
        return _reason_blew_up(f0)
    if kind == EV_STIFF:
        return _reason_stiff(f0)
    if kind == EV_RATE:
        return _reason_rate(f0, law.params.max_estimate_rate)
    if kind == EV_REJECTED:
        return _reason_rejected(describe_code(payload))
    if kind == EV_PROJECTED:
        return _reason_projected(describe_code(payload))
    if kind == EV_MAP_REFUSED:
        why = law._map(np.array([f0, f1, f2]))  # the same map refuses again, with its own reason
        if not isinstance(why, str):
            why = "the compiled (E.6) map failed where the Python map does not (a rounding-level difference)"
        return _reason_map_refused(why)
    raise ValueError(f"unknown MRAC event kind {kind}")
