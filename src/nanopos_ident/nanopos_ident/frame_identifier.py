"""Frame-wise identification of (5.1): the ROS-free core of the `identifier` node (its parameters:
`IdentifierConfig`, `config_from_values`).

`FrameIdentifier.process(first_sample, u, y)` runs one frame of samples through the same
kernels as `nanopos_ident.offline.identify` — the pre-filters of fig. 5.4 (`RegressorFilter`,
§5.3.1) and one adaptive law of Appendix D (`batch` over the frame's samples) — and carries the
filter and law states from frame to frame, so a record cut into frames gives the numbers of
`identify` on the whole record (one kernel, two faces). The defaults of `IdentifierConfig` are
the defaults of `identify` (§5.4.3 tunings in SI units).

What a live stream adds, and what this class does about it:
- a frame whose first sample is not the one expected (a gap, a replay, a bag played again)
  restarts the pre-filters (their states and the law's inter-sample input link, and the EKFs'
  state estimate x̂ = x₀) but keeps θ and its covariance; counted as a gap or out-of-order frame;
- a non-finite sample is dropped (counted) and the filters restart after it, as after a gap;
- a frame at another sample rate, or with u and y of different lengths, is rejected (counted);
- `reconfigure(config)` applies a parameter change: a new method or θ₀ restarts the law from θ₀;
  other tuning of the same method is swapped in with the state kept (`set_params`); new
  pre-filter, signal-chain or input-point settings restart the filters.

Derived values f₀ = √a₀/2π, ζ = a₁/(2√a₀), b₀/a₀ get first-order (delta-method) variances from
the law's θ covariance: the full 3×3 block where the law has one (RLS P, EKF P), the diagonal
otherwise (integral adaptive law).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.ekf import ContinuousEKF, EKFParams, augmented_scale, thesis_order_to_ours
from nanopos_ident.laws.hybrid_ekf import HybridEKF, HybridEKFParams
from nanopos_ident.laws.integral_adaptive import IntegralAdaptiveLaw, IntegralAdaptiveParams
from nanopos_ident.laws.least_squares import LeastSquaresParams, ModifiedLeastSquares
from nanopos_ident.laws.prefilters import Chapter5PrefilterParams, butterworth_lowpass, signal_chain_filter
from nanopos_ident.laws.projection import EstimatorStatus, ParameterBounds, status_from_codes
from nanopos_ident.laws.regressor import (
    MICROMETRE,
    EstimateTrace,
    RecursiveEstimator,
    RegressorFilter,
    derived_with_variance,
    gain_matrix_to_si,
    theta_to_si,
)
from nanopos_ident.offline import (
    METHODS,
    THESIS_IAL_ALPHA0,
    THESIS_IAL_FORGETTING,
    THESIS_Q1_UM,
    THESIS_Q2_UM,
    THESIS_RLS_FORGETTING,
    THESIS_RLS_P0_UM,
    THESIS_SIGMA_Y2_UM2,
    THESIS_SUBSTEPS,
    THESIS_THETA0_UM,
    default_ial_params,
)
from nanopos_plant.parameter_spec import params_from_values

INPUT_POINTS = ("actuator", "command")
EXCITATIONS = ("triangle", "prbs", "custom")
ESTIMATE_NAMES = ("b0", "a1", "a0", "f0_hz", "zeta", "dc_gain")
ESTIMATE_UNITS = ("m/(s^2 V)", "1/s", "1/s^2", "Hz", "-", "m/V")


def _si3(values: ArrayLike) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in np.asarray(values, dtype=float).reshape(3))
    return a, b, c


def _thesis_q_si(q_um: tuple[float, ...]) -> tuple[float, ...]:
    """§5.4.3 Q (thesis order [x₁, x₂, a₀, a₁, b₀], µm) → SI, order [x₁, x₂, b₀, a₁, a₀]."""
    q = thesis_order_to_ours(q_um) * augmented_scale(MICROMETRE) ** 2
    return tuple(float(v) for v in q)


_THETA0 = _si3(theta_to_si(THESIS_THETA0_UM, MICROMETRE))
_RLS_P0 = _si3(gain_matrix_to_si(np.asarray(THESIS_RLS_P0_UM, dtype=float), MICROMETRE))
_IAL_NORMALIZATION = _si3(gain_matrix_to_si(np.full(3, THESIS_IAL_ALPHA0), MICROMETRE))


@dataclass(frozen=True)
class IdentifierConfig:
    """Everything the identifier needs (SI units); the defaults are those of `identify`."""

    method: str = "rls"  # rls (D.1) | ial (D.2) | ekf (D.3.1) | hekf (D.3.2)
    sample_rate_hz: float = 10e3  # fs of the frames (chapter 5: 10 kHz, §5.2.2)
    input_point: str = "actuator"  # actuator: u = applied_voltage (after W_r); command: the DAC command u
    theta0: tuple[float, float, float] = _THETA0  # θ₀ = (b₀, a₁, a₀), §5.4.3
    prefilter_highpass_hz: float = 100.0  # f_lc of W_p (5.3)
    prefilter_resonance_hz: float = 450.0  # f_c of W_p (5.3)
    prefilter_damping: float = 0.1  # ζ of W_p (5.3)
    filter_cutoff_hz: float = 1000.0  # W_r = W_a Butterworth cut-off in the record (§5.2.2); 0 = none
    filter_order: int = 2  # their order
    rls_forgetting_factor: float = THESIS_RLS_FORGETTING  # κ_f (D.3)
    rls_initial_covariance: tuple[float, float, float] = _RLS_P0  # diag P(0) (D.3), SI
    rls_covariance_bound: float = 1e6  # R₀ on ‖D P D‖ (D.3)
    ial_forgetting_factor: float = THESIS_IAL_FORGETTING  # κ_f (D.5), §6.4.2
    ial_normalization: tuple[float, float, float] = _IAL_NORMALIZATION  # diag N of m² (D.6), SI
    ial_adaptive_gain: tuple[float, float, float] = (0.0, 0.0, 0.0)  # diag Γ (D.5); all 0 = scaled to data
    ial_rate: float = 200.0  # 1/s, target rate of the data-scaled Γ (offline.default_ial_params)
    excitation: str = "triangle"  # EKF Q: triangle → Q₁, prbs → Q₂ (§5.4.3), custom → process_noise
    process_noise: tuple[float, ...] = _thesis_q_si(THESIS_Q1_UM)  # diag Q, [x₁, x₂, b₀, a₁, a₀] (D.7)
    measurement_variance: float = THESIS_SIGMA_Y2_UM2 * MICROMETRE**2  # σ_y² = R_d (m²), §5.4.3
    initial_covariance_factor: float = 10.0  # P(0) = factor · Q (§5.4.3)
    hekf_substeps: int = THESIS_SUBSTEPS  # prediction sub-steps per sample (T_s/4, §5.4.3)

    def validated(self) -> IdentifierConfig:
        """Self, or ValueError naming the bad field (the law params are checked too)."""
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.input_point not in INPUT_POINTS:
            raise ValueError(f"input_point must be one of {', '.join(INPUT_POINTS)}, got {self.input_point!r}")
        if self.excitation not in EXCITATIONS:
            raise ValueError(f"excitation must be one of {', '.join(EXCITATIONS)}, got {self.excitation!r}")
        if not self.sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz}")
        if not (self.filter_cutoff_hz == 0 or 0 < self.filter_cutoff_hz < self.sample_rate_hz / 2):
            raise ValueError(f"filter_cutoff_hz must be 0 (no W_r, W_a) or in (0, fs/2 = "
                             f"{self.sample_rate_hz / 2:g}) Hz, got {self.filter_cutoff_hz} (fig. 5.4)")
        if int(self.filter_order) != self.filter_order or self.filter_order < 1:
            raise ValueError(f"filter_order must be an integer >= 1, got {self.filter_order} (6.2)")
        Chapter5PrefilterParams(self.prefilter_highpass_hz, self.prefilter_resonance_hz,
                                self.prefilter_damping).validated()
        if not self.prefilter_resonance_hz < self.sample_rate_hz / 2:
            raise ValueError(f"prefilter_resonance_hz {self.prefilter_resonance_hz:g} must be below fs/2 = "
                             f"{self.sample_rate_hz / 2:g} Hz (5.3)")
        if len(self.ial_adaptive_gain) != 3 or not all(g >= 0 for g in self.ial_adaptive_gain):
            raise ValueError(f"ial_adaptive_gain must be 3 numbers >= 0 (all 0: scaled to the data), "
                             f"got {self.ial_adaptive_gain} (D.5)")
        gains_set = sum(g > 0 for g in self.ial_adaptive_gain)
        if gains_set not in (0, 3):
            raise ValueError(f"ial_adaptive_gain must be all > 0 or all 0 (scaled to the data), "
                             f"got {self.ial_adaptive_gain} (D.5)")
        if not self.ial_rate > 0:
            raise ValueError(f"ial_rate must be > 0, got {self.ial_rate}")
        if not self.initial_covariance_factor > 0:
            raise ValueError(f"initial_covariance_factor must be > 0, got {self.initial_covariance_factor} "
                             "(P(0) = factor · Q, §5.4.3)")
        bounds = self.bounds()
        th0 = np.asarray(self.theta0, dtype=float)
        if len(self.theta0) != 3 or not np.all(np.isfinite(th0)):
            raise ValueError(f"theta0 must be 3 finite numbers (b0, a1, a0), got {self.theta0} (§5.4.3)")
        if self.method != "ial" or gains_set:
            self.law_params(bounds)  # the law's own validated() names its field and equation
        return self

    # -- the pieces of fig. 5.4 -------------------------------------------------------------------
    def bounds(self) -> ParameterBounds:
        """The projection box of `identify`: ParameterBounds.physical(fs)."""
        return ParameterBounds.physical(self.sample_rate_hz)

    def prefilter(self) -> Any:
        return Chapter5PrefilterParams(self.prefilter_highpass_hz, self.prefilter_resonance_hz,
                                       self.prefilter_damping).transfer_function()

    def chain(self) -> Any:
        """W_r W_a (command input) or W_a (actuator input) as in `identify`; None without filters."""
        if self.filter_cutoff_hz == 0:
            return None
        if self.input_point == "command":
            return signal_chain_filter(float(self.filter_cutoff_hz), int(self.filter_order))
        return butterworth_lowpass(float(self.filter_cutoff_hz), int(self.filter_order))

    def regressor_filter(self) -> RegressorFilter:
        hold = "zoh" if self.input_point == "command" else "foh"  # as identify: held command, smooth u_a
        return RegressorFilter(self.prefilter(), self.chain(), self.sample_rate_hz, u_method=hold)

    def ekf_process_noise(self) -> tuple[float, ...]:
        if self.excitation == "custom":
            return tuple(float(v) for v in self.process_noise)
        return _thesis_q_si(THESIS_Q2_UM if self.excitation == "prbs" else THESIS_Q1_UM)

    def law_params(self, bounds: ParameterBounds | None = None, phi: NDArray[np.float64] | None = None) -> Any:
        """The law's params (validated); for the data-scaled IAL gain `phi` is the regressor to scale to."""
        bounds = bounds or self.bounds()
        if self.method == "rls":
            return LeastSquaresParams(
                forgetting_factor=float(self.rls_forgetting_factor),
                initial_covariance=_si3(self.rls_initial_covariance), theta0=_si3(self.theta0),
                covariance_bound=float(self.rls_covariance_bound), bounds=bounds).validated()
        if self.method == "ial":
            if all(g == 0 for g in self.ial_adaptive_gain):
                if phi is None:
                    raise ValueError("the data-scaled IAL gain needs a regressor (first frame)")
                scaled = default_ial_params(phi, np.asarray(self.theta0, dtype=float), bounds, MICROMETRE,
                                             float(self.ial_rate))
                gamma = scaled.adaptive_gain
            else:
                gamma = _si3(self.ial_adaptive_gain)
            return IntegralAdaptiveParams(
                adaptive_gain=gamma, forgetting_factor=float(self.ial_forgetting_factor),
                normalization=_si3(self.ial_normalization), theta0=_si3(self.theta0), bounds=bounds).validated()
        q = self.ekf_process_noise()
        p0 = tuple(float(v) for v in float(self.initial_covariance_factor) * np.asarray(q))
        if self.method == "ekf":
            return EKFParams(process_noise=q, measurement_noise=float(self.measurement_variance) / self.sample_rate_hz,
                             initial_covariance=p0, theta0=_si3(self.theta0), bounds=bounds).validated()
        return HybridEKFParams(process_noise=q, measurement_variance=float(self.measurement_variance),
                               initial_covariance=p0, theta0=_si3(self.theta0), substeps=int(self.hekf_substeps),
                               bounds=bounds).validated()


_FILTER_FIELDS = ("input_point", "prefilter_highpass_hz", "prefilter_resonance_hz", "prefilter_damping",
                  "filter_cutoff_hz", "filter_order")
_RESTART_FIELDS = ("method", "theta0", "sample_rate_hz")


@dataclass
class IdentifierCounters:
    """What happened to the stream since start (reported on /diagnostics)."""

    frames: int = 0  # frames processed
    samples: int = 0  # samples fed to the law
    gaps: int = 0  # frames starting later than expected (filters restarted)
    out_of_order: int = 0  # frames starting earlier than expected (filters restarted)
    nonfinite_samples: int = 0  # NaN/Inf samples dropped (filters restarted after them)
    rejected_frames: int = 0  # frames at another sample rate or with u, y of unequal length
    projected_samples: int = 0  # samples where θ was clipped to the bounds (§5.3.3)
    rejected_updates: int = 0  # samples where the law's update was non-finite and discarded
    law_restarts: int = 0  # method or θ₀ changes

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


def config_from_values(values: Mapping[str, Any]) -> IdentifierConfig:
    """IdentifierConfig from the identifier node's parameter values (ValueError naming the field)."""
    config: IdentifierConfig = params_from_values(IdentifierConfig, values)
    return config


@dataclass(frozen=True)
class FrameEstimate:
    """The estimates after one frame (what the node publishes)."""

    sample: int  # index k of the last sample the estimates include
    method: str
    values: tuple[float, ...]  # ESTIMATE_NAMES order
    covariance_diagonal: tuple[float, ...]  # same order; variances (delta method for the derived ones)
    level: str  # ok | warn | error
    message: str
    law_status: EstimatorStatus
    notes: list[str] = field(default_factory=list)


class FrameIdentifier:
    """Frames in, estimates out (see the module docstring)."""

    def __init__(self, config: IdentifierConfig | None = None) -> None:
        self.config = (config or IdentifierConfig()).validated()
        self.counters = IdentifierCounters()
        self._filter = self.config.regressor_filter()
        self._law: RecursiveEstimator | None = None
        self._next_sample: int | None = None
        self.last_rejection = ""  # why the latest rejected frame was rejected
        self._restart_law()

    # -- state ---------------------------------------------------------------------------------
    @property
    def law(self) -> RecursiveEstimator | None:
        """The adaptive law (None until the first frame for the data-scaled IAL gain)."""
        return self._law

    @property
    def next_sample(self) -> int | None:
        """The first sample index the next frame should carry (None before the first frame)."""
        return self._next_sample

    def _restart_law(self) -> None:
        cfg = self.config
        if cfg.method == "ial" and all(g == 0 for g in cfg.ial_adaptive_gain):
            self._law = None  # built from the first frame's regressor
            return
        self._law = self._make_law(cfg.law_params())

    def _make_law(self, params: Any) -> RecursiveEstimator:
        fs = self.config.sample_rate_hz
        return {"rls": ModifiedLeastSquares, "ial": IntegralAdaptiveLaw, "ekf": ContinuousEKF,
                "hekf": HybridEKF}[self.config.method](params, fs)

    def restart_filters(self) -> None:
        """Zero the pre-filter states and cut the law's inter-sample link; θ and P are kept."""
        self._filter.reset()
        law = self._law
        if law is None:
            return
        law.restart_inputs()  # no integration across the filters' restart
        if isinstance(law, (ContinuousEKF, HybridEKF)):
            law.state[0:2] = law.params.x0  # x̂ of the (filtered) model restarts with the filters (§5.4.3)

    def reconfigure(self, config: IdentifierConfig) -> list[str]:
        """Apply new settings (see the module docstring); returns what was done, for the log."""
        new = config.validated()
        old, self.config = self.config, new
        done: list[str] = []
        if any(getattr(old, f) != getattr(new, f) for f in _FILTER_FIELDS):
            self._filter = new.regressor_filter()
            if self._law is not None:
                self.restart_filters()
            done.append("pre-filters rebuilt and restarted")
        if any(getattr(old, f) != getattr(new, f) for f in _RESTART_FIELDS):
            self._restart_law()
            self.counters.law_restarts += 1
            done.append(f"{new.method} restarted from theta0")
        elif old != new:
            if self._law is None:
                pass  # data-scaled IAL not built yet: the new settings apply when it is
            elif new.method == "ial" and all(g == 0 for g in new.ial_adaptive_gain):
                # keep the gain scaled to the data; take the other new settings
                self._law.set_params(replace(self._law.params, forgetting_factor=float(new.ial_forgetting_factor),
                                             normalization=_si3(new.ial_normalization)))
                done.append("ial tuning changed, state kept")
            else:
                self._law.set_params(new.law_params())
                done.append(f"{new.method} tuning changed, state kept")
        return done

    def warm_up(self) -> None:
        """Run a throw-away copy on a few zero samples, so that the compiled kernels are loaded (or
        compiled) before the first real frame arrives rather than while it waits."""
        FrameIdentifier(self.config).process(0, np.zeros(8), np.zeros(8))

    # -- frames ----------------------------------------------------------------------------------
    def process(self, first_sample: int, u: ArrayLike, y: ArrayLike,
                sample_rate_hz: float | None = None) -> FrameEstimate | None:
        """Run one frame (u in V at `input_point`, y the measured displacement in m).

        Returns the estimates after the frame, or None when the frame was rejected or held no
        finite sample (the reason is in the counters)."""
        cfg = self.config
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        y_arr = np.asarray(y, dtype=float).reshape(-1)
        notes: list[str] = []
        if sample_rate_hz is not None and abs(float(sample_rate_hz) - cfg.sample_rate_hz) > 1e-9 * cfg.sample_rate_hz:
            self.counters.rejected_frames += 1
            self.last_rejection = (f"frame at sample {first_sample} has sample_rate_hz {float(sample_rate_hz):g}, "
                                   f"the identifier runs at {cfg.sample_rate_hz:g}")
            return None
        if u_arr.size != y_arr.size or u_arr.size == 0:
            self.counters.rejected_frames += 1
            self.last_rejection = (f"frame at sample {first_sample}: input has {u_arr.size} samples, "
                                   f"displacement {y_arr.size}")
            return None
        expected = self._next_sample
        if expected is not None and first_sample != expected:
            if first_sample > expected:
                self.counters.gaps += 1
                notes.append(f"gap of {first_sample - expected} samples before sample {first_sample}: "
                             "filters restarted")
            else:
                self.counters.out_of_order += 1
                notes.append(f"frame starts at sample {first_sample}, expected {expected}: filters restarted")
            self.restart_filters()
        finite = np.isfinite(u_arr) & np.isfinite(y_arr)
        codes_all: list[NDArray[np.int64]] = []
        n_bad = int(finite.size - np.count_nonzero(finite))
        if n_bad:
            self.counters.nonfinite_samples += n_bad
            notes.append(f"{n_bad} non-finite samples dropped: filters restarted after them")
        # runs of consecutive finite samples; the filters restart after every dropped sample
        edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(np.int8), [0]])))
        processed = 0
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            if start > 0:
                self.restart_filters()
            codes_all.append(self._run(u_arr[start:stop], y_arr[start:stop]))
            processed += int(stop - start)
        self._next_sample = int(first_sample) + int(u_arr.size)
        if processed == 0 or self._law is None:
            return None
        self.counters.frames += 1
        self.counters.samples += processed
        codes = np.concatenate(codes_all)
        frame_status = status_from_codes(codes)
        self.counters.projected_samples += frame_status.projected_samples
        self.counters.rejected_updates += frame_status.rejected_samples
        return self._estimate(int(first_sample) + int(edges[-1]) - 1, frame_status, notes)

    def _run(self, u: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.int64]:
        z, phi = self._filter.batch(u, y)  # §5.3.1, fig. 5.4
        if self._law is None:
            self._law = self._make_law(self.config.law_params(phi=phi))
        law = self._law
        trace: EstimateTrace
        if isinstance(law, (ModifiedLeastSquares, IntegralAdaptiveLaw)):
            trace = law.batch(phi, z)
        elif isinstance(law, (ContinuousEKF, HybridEKF)):
            trace = law.batch(phi[:, 0], -phi[:, 2])  # ũ = W_r W_a W_p u, ỹ = W_p y_m (§5.3.2)
        else:
            raise TypeError(f"{type(law).__name__} is not one of the laws of {', '.join(METHODS)}")
        return trace.codes

    def _estimate(self, sample: int, frame_status: EstimatorStatus, notes: list[str]) -> FrameEstimate:
        law = self._law
        assert law is not None
        full = getattr(law, "covariance", None)
        if full is not None and full.shape == (5, 5):
            cov = full[2:5, 2:5]  # θ block of the EKF's P over χ = [x₁, x₂, b₀, a₁, a₀]
        elif full is not None:
            cov = full
        else:
            cov = law.covariance_diag
        values, variances = derived_with_variance(law.theta, cov)
        level = frame_status.level
        message = frame_status.reason if frame_status.level != "ok" else ""
        if frame_status.level == "ok" and frame_status.frozen_covariance_samples:
            message = "covariance update frozen: ||P|| > R0 (D.3)"
        if notes:
            if level == "ok":
                level = "warn"
            message = "; ".join([m for m in [message, *notes] if m])
        return FrameEstimate(sample, self.config.method, tuple(values), tuple(variances), level, message,
                             frame_status, notes)

