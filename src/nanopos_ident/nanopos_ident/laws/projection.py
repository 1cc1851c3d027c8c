"""Parameter projection to physical bounds and the estimator health status (thesis §5.3.3, §6.3).

The adaptive laws of Appendix D (least squares, integral adaptive law, EKF) carry no built-in
guarantee that the estimates of θ = (b₀, a₁, a₀) of (5.1) stay physical — for the EKF there is
no convergence proof at all (D.3.3). Every kernel therefore passes its new estimate through
`project_step` after each sample:

* a finite estimate outside the box [lower, upper] is clipped to the box (the orthogonal
  projection for a diagonal adaptation gain), and the sample is flagged "warn";
* a non-finite estimate (or covariance) is discarded, the last good state is kept, and the
  sample is flagged "error".

The per-sample code is a small bit mask so that the numba kernels can return it cheaply;
`status_from_codes` turns one code or a whole trace of them into an `EstimatorStatus` with a
reason a user can act on.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

THETA_NAMES = ("b0", "a1", "a0")  # θ of (5.1)–(5.2), in this order everywhere in nanopos_ident

# Per-sample status bits returned by the kernels.
CODE_OK = 0
CODE_LOWER = 1  # bits 0..2: parameter i clipped to its lower bound
CODE_UPPER = 8  # bits 3..5: parameter i clipped to its upper bound
CODE_NONFINITE = 64  # bit 6: non-finite estimate rejected, last good state kept
CODE_COVARIANCE_FROZEN = 128  # bit 7: covariance update stopped by ‖P‖ > R₀ (D.1), information only


@dataclass(frozen=True)
class ParameterBounds:
    """Box bounds on θ = (b₀ [m s⁻² V⁻¹], a₁ [s⁻¹], a₀ [s⁻²]) of (5.1)."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def validated(self) -> ParameterBounds:
        """Self, or ValueError naming the bad bound."""
        if len(self.lower) != 3 or len(self.upper) != 3:
            raise ValueError(
                f"bounds must have 3 entries (b0, a1, a0) of (5.1), "
                f"got lower={self.lower}, upper={self.upper}"
            )
        for name, lo, hi in zip(THETA_NAMES, self.lower, self.upper, strict=True):
            if math.isnan(lo) or math.isnan(hi) or not lo < hi:
                raise ValueError(f"bounds for {name}: need lower < upper, got lower={lo}, upper={hi} (5.1)")
        return self

    @classmethod
    def physical(
        cls,
        sample_rate_hz: float,
        min_natural_frequency_hz: float = 1.0,
        max_damping: float = 2.0,
        gain_range: tuple[float, float] = (1e-6, 1e6),
    ) -> ParameterBounds:
        """Bounds that keep (5.1) a stable, lightly-to-moderately damped mode below Nyquist.

        a₀ = ω₀² ∈ [(2π f_min)², (2π fs/2)²], a₁ = 2ζω₀ ∈ [0, 2 ζ_max ω_Nyquist],
        b₀ ∈ gain_range (m s⁻² V⁻¹; Table 5.1 gives 0.8–1.1).
        """
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        w_nyq = math.pi * sample_rate_hz
        w_min = 2 * math.pi * min_natural_frequency_hz
        return cls(
            lower=(gain_range[0], 0.0, w_min**2),
            upper=(gain_range[1], 2 * max_damping * w_nyq, w_nyq**2),
        ).validated()

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lower, upper) as float arrays for the kernels."""
        return np.asarray(self.lower, dtype=float), np.asarray(self.upper, dtype=float)


UNBOUNDED = ParameterBounds(lower=(-math.inf,) * 3, upper=(math.inf,) * 3)  # type: ignore[arg-type]


@dataclass(frozen=True)
class EstimatorStatus:
    """Health of an estimator over one sample or a run of samples."""

    level: str  # "ok" | "warn" | "error"
    reason: str  # "" when ok
    projected_samples: int = 0  # samples where θ was clipped to the bounds
    rejected_samples: int = 0  # samples where a non-finite update was rejected
    frozen_covariance_samples: int = 0  # RLS samples with ‖P‖ > R₀ (D.1): not an error

    @property
    def ok(self) -> bool:
        return self.level == "ok"


def describe_code(code: int) -> str:
    """Human-readable reason for one per-sample code."""
    parts = []
    if code & CODE_NONFINITE:
        parts.append("non-finite update rejected, last good estimate kept")
    for i, name in enumerate(THETA_NAMES):
        if code & (CODE_LOWER << i):
            parts.append(f"{name} clipped to its lower bound")
        if code & (CODE_UPPER << i):
            parts.append(f"{name} clipped to its upper bound")
    if code & CODE_COVARIANCE_FROZEN:
        parts.append("covariance update stopped at the bound R0 (D.1)")
    return "; ".join(parts)


def status_from_codes(codes: NDArray[np.integer] | int) -> EstimatorStatus:
    """Summarise per-sample codes: the worst level, the reason of the latest flagged sample."""
    arr = np.atleast_1d(np.asarray(codes, dtype=np.int64))
    nonfinite = (arr & CODE_NONFINITE) != 0
    projected = (arr & (7 * CODE_LOWER | 7 * CODE_UPPER)) != 0
    frozen = (arr & CODE_COVARIANCE_FROZEN) != 0
    n_rej, n_proj, n_frozen = int(nonfinite.sum()), int(projected.sum()), int(frozen.sum())
    if n_rej:
        level = "error"
        last = int(arr[np.flatnonzero(nonfinite)[-1]])
    elif n_proj:
        level = "warn"
        last = int(arr[np.flatnonzero(projected)[-1]])
    else:
        level = "ok"
        last = int(arr[np.flatnonzero(frozen)[-1]]) if n_frozen else 0
    reason = describe_code(last)
    if level != "ok" and arr.size > 1:
        reason += f" (latest of {n_rej + n_proj} flagged samples of {arr.size})"
    return EstimatorStatus(level, reason, n_proj, n_rej, n_frozen)


@numba.njit(cache=True)
def project_step(theta: NDArray[np.float64], lower: NDArray[np.float64], upper: NDArray[np.float64]) -> int:
    """Clip θ (in place) to [lower, upper]; return the status bits of the clipping."""
    code = 0
    for i in range(theta.shape[0]):
        if theta[i] < lower[i]:
            theta[i] = lower[i]
            code |= CODE_LOWER << i
        elif theta[i] > upper[i]:
            theta[i] = upper[i]
            code |= CODE_UPPER << i
    return code


@numba.njit(cache=True)
def all_finite(a: NDArray[np.float64]) -> bool:
    """True when every entry of a is finite (numba helper for the kernels)."""
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True
