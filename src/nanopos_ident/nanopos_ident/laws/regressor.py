"""Regressor and output of the parametric model z = θᵀφ for (5.1), thesis §5.3.1 and §6.4.2,
the estimate type θ = (b₀, a₁, a₀) with its derived quantities, and the µm ↔ SI conversion
of the thesis' tunings.

With W_p(s) a pre-filter of relative degree ≥ 2 and W_r W_a the reconstruction and
anti-aliasing filters already present in the measured y_m (fig. 5.4):

    z = s² W_p(s) y_m,   φ = [W_r W_a W_p u, −s W_p y_m, −W_p y_m]ᵀ   (§5.3.1)

The EKFs of §5.3.2 use the same filtered signals, ũ = φ₀ and ỹ = W_p y_m = −φ₂.

Discretisation: the u channel is fed a held DAC signal, so its filter is discretised with a
zero-order hold (exact); the y channels see a sampled measurement and use a first-order
(triangle) hold, which does not add the half-sample lag a ZOH would (a lag that biases a₁).
"""
from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Self

import control
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.prefilters import (
    DiscreteFilter,
    relative_degree,
    ss_layout,
    ss_layout_state,
    ss_layout_update,
)
from nanopos_ident.laws.projection import (
    CODE_COVARIANCE_FROZEN,
    THETA_NAMES,
    UNBOUNDED,
    EstimatorStatus,
    describe_code,
    status_from_codes,
)
from nanopos_plant.compiled import ESTIMATOR_SIGNATURE, CompiledForm

MICROMETRE = 1e-6  # m; the thesis' signals and tunings are in µm


# -- estimates ------------------------------------------------------------------------------
def derived_parameters(theta: ArrayLike) -> dict[str, float]:
    """f₀ = √a₀/2π (Hz), ζ = a₁/(2√a₀), b₀/a₀ (m/V) of (5.1) from θ = (b₀, a₁, a₀)."""
    b0, a1, a0 = (float(v) for v in np.asarray(theta, dtype=float).reshape(3))
    if a0 > 0:
        w0 = math.sqrt(a0)
        return {"f0_hz": w0 / (2 * math.pi), "damping": a1 / (2 * w0), "dc_gain": b0 / a0}
    return {"f0_hz": math.nan, "damping": math.nan, "dc_gain": math.nan}


def derived_with_variance(theta: ArrayLike, covariance: ArrayLike) -> tuple[list[float], list[float]]:
    """(values, variances) of (b₀, a₁, a₀, f₀, ζ, b₀/a₀) with first-order propagation of the θ covariance.

    `covariance` is the 3×3 covariance of θ or its diagonal (cross terms then taken as 0). The one
    propagation of the suite: the identifier node, the MRAC node (the diagonal of its estimator) and
    `nanopos ident` publish these variances."""
    b0, a1, a0 = (float(v) for v in np.asarray(theta, dtype=float).reshape(3))
    cov = np.asarray(covariance, dtype=float)
    cov = np.diag(cov.reshape(3)) if cov.ndim == 1 else cov.reshape(3, 3)
    values = [b0, a1, a0]
    variances = [float(cov[0, 0]), float(cov[1, 1]), float(cov[2, 2])]
    if not a0 > 0:
        return values + [math.nan] * 3, variances + [math.nan] * 3
    w0 = math.sqrt(a0)
    f0, zeta, dc = w0 / (2 * math.pi), a1 / (2 * w0), b0 / a0  # f₀, ζ, b₀/a₀ of (5.1)
    jac = np.array([
        [0.0, 0.0, 1.0 / (4 * math.pi * w0)],  # ∂f₀/∂θ
        [0.0, 1.0 / (2 * w0), -a1 / (4 * a0 * w0)],  # ∂ζ/∂θ
        [1.0 / a0, 0.0, -b0 / a0**2],  # ∂(b₀/a₀)/∂θ
    ])
    with np.errstate(invalid="ignore", over="ignore"):
        # 0·inf (a variance the law leaves undefined) must not poison the derived value that does not
        # depend on it: only the entries with a non-zero Jacobian enter.
        derived_var = []
        for row in jac:
            used = np.flatnonzero(row)
            sub = cov[np.ix_(used, used)]
            derived_var.append(float(row[used] @ sub @ row[used]))
    return values + [f0, zeta, dc], variances + derived_var


@dataclass(frozen=True)
class ParameterEstimate:
    """θ = (b₀ [m s⁻² V⁻¹], a₁ [s⁻¹], a₀ [s⁻²]) of (5.1), covariance diagonal, derived values."""

    b0: float
    a1: float
    a0: float
    covariance_diag: tuple[float, float, float]  # same units squared, same order
    f0_hz: float
    damping: float
    dc_gain: float  # b₀/a₀, m/V

    @classmethod
    def from_theta(cls, theta: ArrayLike, covariance_diag: ArrayLike) -> ParameterEstimate:
        th = np.asarray(theta, dtype=float).reshape(3)
        cov = tuple(float(v) for v in np.asarray(covariance_diag, dtype=float).reshape(3))
        return cls(float(th[0]), float(th[1]), float(th[2]), cov, **derived_parameters(th))  # type: ignore[arg-type]

    @property
    def theta(self) -> NDArray[np.float64]:
        return np.array([self.b0, self.a1, self.a0])

    def as_dict(self) -> dict[str, float]:
        out = {name: float(v) for name, v in zip(THETA_NAMES, self.theta, strict=True)}
        out.update({f"var_{n}": float(v) for n, v in zip(THETA_NAMES, self.covariance_diag, strict=True)})
        out.update(f0_hz=self.f0_hz, damping=self.damping, dc_gain=self.dc_gain)
        return out


def theta_from_model(gain: float, damping: float, natural_frequency: float) -> NDArray[np.float64]:
    """θ = (β₀, 2ζω₀, ω₀²) of (5.1) from a mode (β₀ m s⁻² V⁻¹, ζ, ω₀ rad/s)."""
    return np.array([gain, 2 * damping * natural_frequency, natural_frequency**2])


def model_tf(theta: ArrayLike) -> control.TransferFunction:
    """G_w(s) = b₀/(s² + a₁ s + a₀) (5.1)."""
    b0, a1, a0 = np.asarray(theta, dtype=float).reshape(3)
    return control.tf([b0], [1.0, a1, a0])


# -- unit conversion of the thesis tunings -----------------------------------------------------
def regressor_scale(length_unit: float = MICROMETRE) -> NDArray[np.float64]:
    """S with φ_SI = S φ_thesis for φ = [u, −ẇ, −w]: diag(1, L, L)."""
    return np.array([1.0, length_unit, length_unit])


def theta_to_si(theta: ArrayLike, length_unit: float = MICROMETRE) -> NDArray[np.float64]:
    """θ in the thesis' µm units → SI: b₀ scales with the length unit, a₁ and a₀ do not."""
    return np.asarray(theta, dtype=float).reshape(3) * np.array([length_unit, 1.0, 1.0])


def gain_matrix_to_si(matrix_thesis: ArrayLike, length_unit: float = MICROMETRE) -> NDArray[np.float64]:
    """A P, Γ or normalisation weight in the thesis' units → SI: S⁻¹ M S⁻¹.

    This is the map that leaves the laws (D.1)–(D.6) unchanged when φ = S φ_thesis,
    θ = diag(L, 1, 1) θ_thesis and z = L z_thesis: m² and the trajectories of θ are the same.
    """
    m = np.asarray(matrix_thesis, dtype=float)
    s_inv = 1.0 / regressor_scale(length_unit)
    if m.ndim == 1:
        return m * s_inv**2
    return s_inv[:, None] * m * s_inv[None, :]


# -- regressor filter -----------------------------------------------------------------------------
@dataclass(frozen=True)
class RegressorSample:
    """One sample of the filtered signals: z, φ (5.3.1) and the EKF signals ũ, ỹ (5.3.2)."""

    z: float
    phi: NDArray[np.float64]

    @property
    def u_tilde(self) -> float:
        return float(self.phi[0])

    @property
    def y_tilde(self) -> float:
        return float(-self.phi[2])


def _derivative_outputs(prefilter: control.TransferFunction) -> control.StateSpace:
    """One state-space system y_m → [s² W_p, s W_p, W_p] y_m sharing the states of W_p."""
    if relative_degree(prefilter) < 2:
        raise ValueError(
            f"prefilter must have relative degree >= 2 so that s^2 W_p(s) is proper (§5.3.1), "
            f"got relative degree {relative_degree(prefilter)}"
        )
    sys = control.ss(prefilter)
    a, b, c = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C))
    # Relative degree ≥ 2 ⇒ D = 0 and C B = 0, so s W_p = C A x and s² W_p = C A² x + C A B y.
    c_out = np.vstack([c @ a @ a, c @ a, c])
    d_out = np.array([[float((c @ a @ b)[0, 0])], [0.0], [0.0]])
    return control.ss(a, b, c_out, d_out)


# The compiled form of RegressorFilter (ESTIMATOR_SIGNATURE, code always 0, w = [u_k, y_k]):
#   data  = [z, φ₀, φ₁, φ₂ | y-filter outputs (3) | u-filter ss_layout | y-filter ss_layout]
#   index = [n_u, base of the u layout, n_y, base of the y layout]
# After each sample data[0:4] = [z_k, φ_k] (REGRESSOR_OUTPUTS): what `update` returns; the EKFs'
# inputs are ũ = data[1], ỹ = −data[3]; an RLS / IAL form takes w = [φ₀, φ₁, φ₂, z] = data[[1, 2, 3, 0]].
REGRESSOR_OUTPUTS = slice(0, 4)
_RF_Y_OUT = 4


@numba.njit(ESTIMATOR_SIGNATURE, cache=True)
def regressor_form_step(data: NDArray[np.float64], index: NDArray[np.int64], w: NDArray[np.float64]) -> int:
    """`RegressorFilter.update` with w = [u, y]: φ₀ from the input path, [s² W_p, s W_p, W_p] y_m from
    the output path, z and φ into data[0:4] (§5.3.1); returns 0."""
    ss_layout_update(data, index[1], index[0], 1, 1, w, 0, 1)  # φ₀ = W_r W_a W_p u
    ss_layout_update(data, index[3], index[2], 1, 3, w, 1, _RF_Y_OUT)
    data[0] = data[_RF_Y_OUT]  # z = s² W_p y_m
    data[2] = -data[_RF_Y_OUT + 1]  # φ₁ = −s W_p y_m
    data[3] = -data[_RF_Y_OUT + 2]  # φ₂ = −W_p y_m
    return 0


class RegressorFilter:
    """z and φ of §5.3.1 from the applied voltage u (V, u_a scale) and measured y_m (m).

    `chain` is W_r W_a (None when the record has no such filters); `prefilter` is W_p.
    `update(u_k, y_k)` gives sample k; `batch(u, y)` a whole record; both share state.
    """

    def __init__(
        self,
        prefilter: control.TransferFunction,
        chain: control.TransferFunction | None,
        sample_rate_hz: float,
        y_method: str = "foh",
        u_method: str = "zoh",
    ) -> None:
        u_path = prefilter if chain is None else control.tf(chain) * prefilter
        self.prefilter = prefilter
        self.chain = chain
        self.sample_rate_hz = float(sample_rate_hz)
        self._u_filter = DiscreteFilter(u_path, sample_rate_hz, u_method)
        self._y_filter = DiscreteFilter(_derivative_outputs(prefilter), sample_rate_hz, y_method)

    @property
    def input_filter(self) -> DiscreteFilter:
        """The discrete filter of the input path (pre-filter, and the chain if any)."""
        return self._u_filter

    @property
    def output_filter(self) -> DiscreteFilter:
        """The discrete filter giving the pre-filtered output and its derivatives."""
        return self._y_filter

    def reset(self) -> None:
        """Zero all filter states."""
        self._u_filter.reset()
        self._y_filter.reset()

    def update(self, u: float, y: float) -> RegressorSample:
        """(z_k, φ_k) for the applied voltage u_k and the measurement y_k."""
        phi_u = self._u_filter.step(u)[0]
        zy = self._y_filter.step(y)
        return RegressorSample(float(zy[0]), np.array([phi_u, -zy[1], -zy[2]]))  # §5.3.1

    def compiled_form(self, samples: int) -> CompiledForm:
        """`update` as a compiled form (`regressor_form_step`, ESTIMATOR_SIGNATURE with code 0,
        w = [u, y]): z_k and φ_k at data[REGRESSOR_OUTPUTS] after each sample; `store()` hands both
        filter states back."""
        fu, fy = self._u_filter, self._y_filter
        nu, ny = fu.a.shape[0], fy.a.shape[0]
        u_layout = ss_layout(fu.a, fu.b, fu.c, fu.d, fu.state)
        y_layout = ss_layout(fy.a, fy.b, fy.c, fy.d, fy.state)
        base_u = _RF_Y_OUT + 3
        base_y = base_u + u_layout.size
        data = np.concatenate([np.zeros(base_u), u_layout, y_layout]).astype(np.float64)
        u_state, y_state = ss_layout_state(nu, 1, 1, base_u), ss_layout_state(ny, 1, 3, base_y)

        def store() -> None:
            fu.state = data[u_state].copy()
            fy.state = data[y_state].copy()

        index = np.array([nu, base_u, ny, base_y], dtype=np.int64)
        return CompiledForm(regressor_form_step, data, index, store, role="estimator")

    def batch(self, u: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(z[N], φ[N, 3]) for arrays u[N], y[N]."""
        u_arr = np.asarray(u, dtype=float).ravel()
        y_arr = np.asarray(y, dtype=float).ravel()
        if u_arr.shape != y_arr.shape:
            raise ValueError(f"u and y must have the same length, got {u_arr.size} and {y_arr.size}")
        phi_u = self._u_filter.filter(u_arr)[:, 0]
        zy = self._y_filter.filter(y_arr)
        phi = np.column_stack([phi_u, -zy[:, 1], -zy[:, 2]])  # §5.3.1
        return zy[:, 0].copy(), phi


# -- the common face of the recursive estimators ------------------------------------------------
@dataclass(frozen=True)
class EstimateTrace:
    """Per-sample output of an estimator's batch face: θ_k, covariance diagonal, status codes."""

    theta: NDArray[np.float64]  # [N, 3] (b0, a1, a0)
    covariance_diag: NDArray[np.float64]  # [N, 3]
    codes: NDArray[np.int64]  # [N] status bits (projection.py)

    def __len__(self) -> int:
        return int(self.theta.shape[0])

    @property
    def status(self) -> EstimatorStatus:
        return status_from_codes(self.codes)

    @property
    def final(self) -> ParameterEstimate:
        return ParameterEstimate.from_theta(self.theta[-1], self.covariance_diag[-1])

    def derived(self) -> dict[str, NDArray[np.float64]]:
        """f0_hz, damping and dc_gain traces from θ_k."""
        b0, a1, a0 = self.theta[:, 0], self.theta[:, 1], self.theta[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            w0 = np.sqrt(np.where(a0 > 0, a0, np.nan))
            return {"f0_hz": w0 / (2 * np.pi), "damping": a1 / (2 * w0), "dc_gain": b0 / a0}


class WithTheta0:
    """Mixin of the estimators' frozen params dataclasses: the same tuning from another θ₀."""

    def with_theta0(self, theta0: ArrayLike) -> Self:
        """A copy with θ₀ = (b₀, a₁, a₀) (SI), every other field kept."""
        b0, a1, a0 = (float(v) for v in np.asarray(theta0, dtype=float).reshape(3))
        return dataclasses.replace(self, theta0=(b0, a1, a0))  # type: ignore[type-var]


@dataclass
class EstimatorBookkeeping:
    """What a RecursiveEstimator keeps besides its state: the previous sample's inputs and the
    counters of the per-sample codes (projected, rejected, covariance frozen)."""

    previous_inputs: NDArray[np.float64]
    has_previous: bool
    last_code: int
    last_flag: int
    codes_seen: int
    projected: int
    rejected: int
    frozen: int


class RecursiveEstimator(ABC):
    """Shared per-sample / batch faces; subclasses supply the compiled step and batch kernels.

    `update(...)` integrates the law from the previous sample to this one (the first call
    only stores its inputs) and returns θ_k = (b₀, a₁, a₀); `batch(...)` does the same over
    arrays with the same kernel and continues from the current state.
    """

    n_inputs: int = 0  # values per sample fed to the kernel

    def __init__(self, params: Any, sample_rate_hz: float) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.sample_rate_hz = float(sample_rate_hz)
        self.dt = 1.0 / self.sample_rate_hz
        self._params = params.validated()
        self._prev = np.zeros(self.n_inputs)
        self._has_prev = False
        self._last_code = 0
        self._codes_seen = 0
        self._n_proj = 0
        self._n_rej = 0
        self._n_frozen = 0
        self._last_flag = 0
        self.reset()

    # subclass hooks ----------------------------------------------------------------------------
    @abstractmethod
    def _initial_state(self, theta0: NDArray[np.float64]) -> NDArray[np.float64]: ...

    @abstractmethod
    def _step(self, prev: NDArray[np.float64], cur: NDArray[np.float64]) -> int: ...

    @abstractmethod
    def _run(
        self, inputs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]: ...

    @abstractmethod
    def _theta(self) -> NDArray[np.float64]: ...

    @abstractmethod
    def _covariance_diag(self) -> NDArray[np.float64]: ...

    # public face --------------------------------------------------------------------------------
    @property
    def params(self) -> Any:
        return self._params

    def set_params(self, params: Any) -> None:
        """New tuning from the next sample on; the estimate and law state are kept."""
        self._params = params.validated()
        self._configure()

    def _configure(self) -> None:
        lower, upper = (self._params.bounds or UNBOUNDED).arrays()
        self._lower, self._upper = lower, upper

    # -- the compiled forms' access to the per-sample bookkeeping (nanopos_plant.compiled) -----------
    _linear = True  # inputs linear across the interval (the EKFs set their `hold`)

    @property
    def bounds_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lower, upper) of the projection (the arrays the kernels read)."""
        return self._lower, self._upper

    @property
    def linear_hold(self) -> bool:
        """Inputs interpolated linearly over the sample interval (False: held)."""
        return bool(self._linear)

    def bookkeeping(self) -> EstimatorBookkeeping:
        """The previous inputs and the code counters `update` keeps, for a compiled form."""
        return EstimatorBookkeeping(self._prev.copy(), bool(self._has_prev), int(self._last_code),
                                    int(self._last_flag), int(self._codes_seen), int(self._n_proj),
                                    int(self._n_rej), int(self._n_frozen))

    def restore_bookkeeping(self, kept: EstimatorBookkeeping) -> None:
        """Take the bookkeeping back from a compiled form that ran samples of this estimator."""
        self._prev = np.array(kept.previous_inputs, dtype=float)
        self._has_prev = bool(kept.has_previous)
        self._last_code, self._last_flag, self._codes_seen = kept.last_code, kept.last_flag, kept.codes_seen
        self._n_proj, self._n_rej, self._n_frozen = kept.projected, kept.rejected, kept.frozen

    def restart_inputs(self) -> None:
        """Forget the previous sample's inputs (θ̂ and P are kept): the next `update` only stores
        its inputs, as at the start of a record (after the regressor's pre-filters restarted, the
        law must not integrate across the jump)."""
        self._has_prev = False

    def reset(self, theta0: ArrayLike | None = None) -> None:
        """Restart from θ₀ (the params' theta0 when None) with the initial covariance/gain."""
        self._configure()
        th0 = np.asarray(self._params.theta0 if theta0 is None else theta0, dtype=float).reshape(3)
        if not np.all(np.isfinite(th0)):
            raise ValueError(f"theta0 must be finite, got {th0}")
        self.state = self._initial_state(th0.copy())
        self._has_prev = False
        self._last_code = 0
        self._n_proj = self._n_rej = self._n_frozen = self._codes_seen = 0
        self._last_flag = 0

    def _record(self, codes: NDArray[np.int64]) -> None:
        if codes.size == 0:
            return
        st = status_from_codes(codes)
        self._n_proj += st.projected_samples
        self._n_rej += st.rejected_samples
        self._n_frozen += st.frozen_covariance_samples
        self._codes_seen += int(codes.size)
        self._last_code = int(codes[-1])
        flagged = np.flatnonzero(codes & ~CODE_COVARIANCE_FROZEN)
        if flagged.size:
            self._last_flag = int(codes[flagged[-1]])

    def _update(self, cur: NDArray[np.float64]) -> NDArray[np.float64]:
        code = self._step(self._prev, cur) if self._has_prev else 0
        self._prev[:] = cur
        self._has_prev = True
        self._record(np.array([code], dtype=np.int64))
        return self._theta().copy()

    def _batch(self, inputs: NDArray[np.float64]) -> EstimateTrace:
        theta, cov, codes = self._run(np.ascontiguousarray(inputs, dtype=float))
        self._record(codes)
        return EstimateTrace(theta, cov, codes)

    @property
    def theta(self) -> NDArray[np.float64]:
        """Current θ = (b₀, a₁, a₀)."""
        return self._theta().copy()

    @property
    def covariance_diag(self) -> NDArray[np.float64]:
        return self._covariance_diag().copy()

    @property
    def estimate(self) -> ParameterEstimate:
        return ParameterEstimate.from_theta(self._theta(), self._covariance_diag())

    @property
    def last_status(self) -> EstimatorStatus:
        """Status of the latest sample."""
        return status_from_codes(self._last_code)

    @property
    def status(self) -> EstimatorStatus:
        """Status since reset: worst level seen, reason of the latest flagged sample, counts."""
        level = "error" if self._n_rej else "warn" if self._n_proj else "ok"
        reason = describe_code(self._last_flag) if level != "ok" else ""
        return EstimatorStatus(level, reason, self._n_proj, self._n_rej, self._n_frozen)
