"""Chapter-4 analysis: the modified PI loop (§4.3.2, §4.4.1) and the plug-in RC block (§4.3.1, §4.4.2).

Generic loop measures (bandwidth of E, H2/H∞ norms, margins, the flatness cost (3.14)) come from
`nanopos_control.analysis`; this module adds what is specific to chapter 4:

- the proportional-gain bound k_p* (4.19) and the integral-gain stability limit;
- the min–max real-part cut-off (4.20) and the (3.15) re-tuning of (k_i, ω_c) at fixed k_p;
- the margins as the thesis reads them (phase margin at the *first* gain crossover);
- T̄ = L̄S̄ of the measured displacement (the T̄ of (4.8)–(4.14)), the noise σ_w = √S_nw ‖T̄‖₂;
- the RC criteria (4.9), (4.11), the closed-loop weight (4.13), the robust criterion (4.14), the
  W_T cost (4.22) and its minimiser, the delay-tuning cost J(τ_δ) and its minimiser (Table 4.4),
  and the noise of fig. 4.14 (σ_w with and without RC, delay-independent bounds, two estimates).

Conventions. Frequencies in rad/s unless the name says _hz. ‖·‖₂ is the standard H2 norm
(1/2π ∫_{−∞}^{∞}|G(jω)|² dω)^½, and σ_w = √S_nw·‖T̄‖₂ with √S_nw the one-sided sensor density
(7.9 pm/√Hz, §4.4.1) — the thesis' formula; it reproduces its 0.34/0.31/0.48 nm.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import control
import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from nanopos_control.analysis import (
    ClosedLoopLTI,
    LoopPlant,
    bandwidth_hz,
    close_loop,
    flatness_cost,
    frequency_response,
    h2_norm,
    is_stable,
    loop_plant,
    plant_source,
)
from nanopos_control.laws.proportional_integral import ProportionalIntegral, ProportionalIntegralParams
from nanopos_control.laws.repetitive import RepetitiveParams, filter_responses, q_r_state_space
from nanopos_control.tuning.optimise import cost_frequencies_hz

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
TWO_PI = 2.0 * math.pi
PRESET = "table_4_1"
SAMPLE_RATE_HZ = 100e3  # §4.5.1
SENSOR_NOISE_DENSITY = 7.9e-12  # √S_nw, m/√Hz: 2.5 nm RMS over 100 kHz (§4.4.1)


# ==============================================================================================
# plant and PI loop
# ==============================================================================================
def chapter4_plant(include_instrumentation: bool = False, preset: Any = PRESET) -> LoopPlant:
    """The Table 4.1 stage with W_r = W_a; amplifier and sensor dynamics neglected as in §4.2."""
    return loop_plant(preset, channels=("displacement",), include_instrumentation=include_instrumentation)


def ch4_plant(plant: Any = None) -> LoopPlant:
    """The plant of the chapter-4 functions: None → `chapter4_plant()`; a preset name, StagePreset or
    stage file → its displacement-only plant without amplifier and sensor bandwidths (§4.2); a
    python-control plant (system read as u in V → displacement in m, plant file, `module:attribute`) or
    a LoopPlant as `analysis.resolve_plant` converts it. The PI law sets W_r = W_a on every form."""
    if plant is None:
        return chapter4_plant()
    source = plant_source(plant)
    return source if isinstance(source, LoopPlant) else chapter4_plant(preset=source)


def pi_loop(params: ProportionalIntegralParams, plant: Any = None) -> ClosedLoopLTI:
    """The modified PI law (4.17) closed around `plant` (see `ch4_plant`; default the Table 4.1
    stage), filters set from `params`."""
    lp = ch4_plant(plant)
    return close_loop(ProportionalIntegral(params, SAMPLE_RATE_HZ), lp)


def modal_response(sys: control.StateSpace, frequencies_hz: FloatArray) -> ComplexArray:
    """SISO G(j2πf) through the eigen-decomposition of A (fast for long grids in tuning loops):
    G = (C V) diag(1/(jω − λ)) (V⁻¹ B) + D. Falls back to python-control for a defective A."""
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    jw = 1j * TWO_PI * np.asarray(frequencies_hz, dtype=float)
    lam, vec = np.linalg.eig(a)
    if np.linalg.cond(vec) > 1e8:
        return frequency_response(sys, frequencies_hz)
    cv = (c @ vec)[0]
    vb = np.linalg.solve(vec, b)[:, 0]
    return np.asarray((cv * vb)[None, :] / (jw[:, None] - lam[None, :]), dtype=complex).sum(axis=1) + d[0, 0]


def measured_complementary(loop: ClosedLoopLTI) -> control.StateSpace:
    """T̄ = L̄/(1 + L̄) = L̄S̄ from r to y_m, the T̄ of (4.8)–(4.14); also −N of (3.9) for n_y."""
    return control.ss(control.feedback(loop.loop_gain, 1))


def proportional_gain_limit(gain: float, damping: float, natural_frequency: float, sensor_cutoff: float) -> float:
    """k_p* of (4.19): Routh–Hurwitz bound of k_p on β₀/(s²+2ζω₀s+ω₀²) behind ω_c/(s+ω_c) (4.18).

    `gain` β₀ (m s⁻² V⁻¹), rad/s for the frequencies; returns V/m.
    """
    for name, value in (("gain", gain), ("damping", damping), ("natural_frequency", natural_frequency),
                        ("sensor_cutoff", sensor_cutoff)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0 (4.19), got {value}")
    w0, z, wc = natural_frequency, damping, sensor_cutoff
    return 2 * z * w0 * (w0**2 + 2 * z * w0 * wc + wc**2) / (wc * gain)  # (4.19)


def max_pole_real_part(params: ProportionalIntegralParams, plant: Any = None) -> float:
    """Largest real part of the closed-loop eigenvalues, rad/s (the inner term of (4.20))."""
    poles = pi_loop(params, plant).poles()
    return float(np.max(poles.real))


def minmax_real_part_cutoff(
    proportional_gain: float,
    integral_gain: float,
    plant: Any = None,
    bounds_hz: tuple[float, float] = (50.0, 50e3),
    points: int = 60,
) -> tuple[float, float]:
    """(f_c, max Re λ) minimising the largest closed-loop real part over the filter cut-off (4.20).

    A log grid over `bounds_hz` finds the basin (the function has several local minima), then a
    bounded scalar search refines it. Returns f_c in Hz and the attained max Re λ in rad/s.
    """
    lp = ch4_plant(plant)

    def cost(log_fc: float) -> float:
        p = ProportionalIntegralParams(proportional_gain, integral_gain, float(10.0**log_fc))
        return max_pole_real_part(p, lp)

    grid = np.linspace(math.log10(bounds_hz[0]), math.log10(bounds_hz[1]), points)
    values = np.array([cost(x) for x in grid])
    k = int(np.argmin(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, points - 1)]
    res = scipy.optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
    best = float(res.x) if res.fun <= values[k] else float(grid[k])
    return 10.0**best, float(min(res.fun, values[k]))


def integral_gain_limit(
    proportional_gain: float, filter_cutoff_hz: float, plant: Any = None,
    bracket: tuple[float, float] = (1e6, 1e12),
) -> float:
    """Largest k_i (V/(m s)) with a stable PI loop at this k_p and f_c, by bisection on stability."""
    lp = ch4_plant(plant)

    def stable(ki: float) -> bool:
        return max_pole_real_part(ProportionalIntegralParams(proportional_gain, ki, filter_cutoff_hz), lp) < 0

    lo, hi = bracket
    if not stable(lo):
        raise ValueError(f"loop unstable already at k_i = {lo:g}; widen the bracket")
    if stable(hi):
        raise ValueError(f"loop still stable at k_i = {hi:g}; widen the bracket")
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
        if hi / lo < 1 + 1e-7:
            break
    return lo


def first_crossover_margins(loop_gain: control.StateSpace, frequencies_hz: FloatArray | None = None) -> tuple[
    float, float, float
]:
    """(gain margin dB, phase margin deg at the lowest-frequency gain crossover, crossover Hz).

    The thesis reads the phase margin at the first crossover of |L̄| = 1 (§4.4.1: 61.6°, 96.3°);
    python-control's `stability_margins` (and `analysis.margins`) report the smallest over all
    crossings, which for the lightly damped nominal loop lies at the resonance.
    """
    f = frequencies_hz if frequencies_hz is not None else np.logspace(-2, 5, 20000)
    resp = frequency_response(loop_gain, f)
    # gain margin: smallest 1/|L| where the unwrapped phase crosses −180° + k·360°
    phase = np.unwrap(np.angle(resp))
    turns = np.floor((phase + math.pi) / TWO_PI)
    cross = np.nonzero(turns[:-1] != turns[1:])[0]
    gm_db = math.inf
    for i in cross:
        lo, hi = float(f[i]), float(f[i + 1])
        target = -math.pi + TWO_PI * max(turns[i], turns[i + 1])
        for _ in range(60):  # bisection; the phase moves < π within one grid step
            mid = math.sqrt(lo * hi)
            ph = phase[i] + float(np.angle(frequency_response(loop_gain, [mid])[0] / resp[i]))
            lo, hi = (mid, hi) if (ph - target) * (phase[i] - target) > 0 else (lo, mid)
        gm_db = min(gm_db, -20 * math.log10(abs(frequency_response(loop_gain, [math.sqrt(lo * hi)])[0])))
    above = np.abs(resp) >= 1.0
    idx = np.nonzero(above[:-1] != above[1:])[0]
    if idx.size == 0:
        return gm_db, math.inf, math.nan

    def excess(x: float) -> float:
        return abs(frequency_response(loop_gain, [x])[0]) - 1.0

    fx = float(scipy.optimize.brentq(excess, float(f[idx[0]]), float(f[idx[0] + 1]), xtol=1e-10 * float(f[idx[0]])))
    phase_deg = math.degrees(float(np.angle(frequency_response(loop_gain, [fx])[0])))
    return gm_db, 180.0 + phase_deg, fx


@dataclass(frozen=True)
class PIMeasures:
    """Chapter-4 figures of merit of one modified-PI tuning (§4.4.1), SI units."""

    stable: bool
    gain_margin_db: float
    phase_margin_deg: float  # at the first gain crossover (thesis reading)
    crossover_hz: float
    peak_t_db: float  # max |T̄(jω)|, dB (fig. 4.8a: 18 → 0.88 dB)
    bandwidth_hz: float  # first −3 dB crossing of |1 − T̄| (§3.3.1), Hz
    h2_t: float  # ‖T̄‖₂ (standard H2 norm), √Hz
    sigma_w: float  # √S_nw ‖T̄‖₂, m
    robust_4_21: float | None  # ‖δ_w T̄‖∞ (4.21) when a weight is given


def pi_measures(
    params: ProportionalIntegralParams,
    plant: Any = None,
    uncertainty: control.TransferFunction | control.StateSpace | None = None,
    noise_density: float = SENSOR_NOISE_DENSITY,
    frequencies_hz: FloatArray | None = None,
) -> PIMeasures:
    """Margins, peak, bandwidth and noise of the modified PI loop (§4.4.1)."""
    loop = pi_loop(params, plant)
    f = frequencies_hz if frequencies_hz is not None else np.logspace(-1, math.log10(SAMPLE_RATE_HZ / 2), 6000)
    t_bar = measured_complementary(loop)
    stable = is_stable(t_bar)
    gm, pm, fx = first_crossover_margins(loop.loop_gain)
    t_resp = frequency_response(t_bar, f)
    e_bar = control.ss(control.ss([], [], [], [[1.0]]) - t_bar)
    h2 = h2_norm(t_bar) if stable else math.inf
    robust = None
    if uncertainty is not None:
        robust = float(np.max(np.abs(t_resp * frequency_response(uncertainty, f))))  # (4.21)
    return PIMeasures(
        stable=stable,
        gain_margin_db=gm,
        phase_margin_deg=pm,
        crossover_hz=fx,
        peak_t_db=float(20 * np.log10(np.max(np.abs(t_resp)))),
        bandwidth_hz=bandwidth_hz(e_bar, f) if stable else math.nan,
        h2_t=h2,
        sigma_w=noise_density * h2,
        robust_4_21=robust,
    )


def tune_pi(
    proportional_gain: float,
    x0: tuple[float, float],
    plant: Any = None,
    frequencies_hz: FloatArray | None = None,
    uncertainty: control.TransferFunction | control.StateSpace | None = None,
) -> tuple[ProportionalIntegralParams, float]:
    """(3.15) at fixed k_p: minimise J = ‖1 − |T̄|‖₂ (3.14) over (k_i, f_c), Nelder–Mead from x0.

    x0 = (k_i in V/(m s), f_c in Hz). Unstable points cost +inf; with `uncertainty` δ_w, points
    violating (4.21) too (the chapter-4 form of the constraint γ_s < 1 of (3.15)). J is taken on
    the project's grid of (3.14), `tuning.optimise.cost_frequencies_hz` (300 log points from 1 Hz
    to f_s/2; the thesis states none). On a linear 1 Hz grid to 5 kHz instead, the optimum moves
    by +0.6 % in k_i and +1 % in f_c.
    """
    lp = ch4_plant(plant)
    f = frequencies_hz if frequencies_hz is not None else cost_frequencies_hz(SAMPLE_RATE_HZ)
    weight = None if uncertainty is None else frequency_response(uncertainty, f)

    def cost(x: FloatArray) -> float:
        ki, fc = float(np.exp(x[0])), float(np.exp(x[1]))
        loop = pi_loop(ProportionalIntegralParams(proportional_gain, ki, fc), lp)
        t_bar = measured_complementary(loop)
        if not is_stable(t_bar):
            return math.inf
        t_resp = modal_response(t_bar, f)
        if weight is not None and np.max(np.abs(t_resp * weight)) >= 1:
            return math.inf
        return flatness_cost(t_resp, f)  # (3.14)

    res = scipy.optimize.minimize(
        cost, np.log(np.asarray(x0, dtype=float)), method="Nelder-Mead",
        options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 2000},
    )
    ki, fc = float(np.exp(res.x[0])), float(np.exp(res.x[1]))
    return ProportionalIntegralParams(proportional_gain, ki, fc), float(res.fun)


# ==============================================================================================
# uncertainty weight of fig. 4.3 (stated, not given numerically in the thesis)
# ==============================================================================================
@dataclass(frozen=True)
class OverboundingWeight:
    """Open-loop multiplicative weight δ_w(s) of (4.4): a low-frequency gain uncertainty that
    fades towards the first resonance plus a rising high-frequency part for the modes the model
    (4.3) omits:

        δ_w(s) = δ₀ ω_l/(s + ω_l) + (s/ω_h)² / (1 + s/(ρ ω_h))²

    The thesis draws its over-bounding weight (fig. 4.3) but prints no numbers; the defaults
    are read from its text: δ₀ = 0.8 (the 80 % ≈ −2 dB gain change of fig. 4.2), a corner at
    250 Hz so the gain uncertainty has faded to ≈ 0.3 at the 704 Hz resonance (§4.2.2: "the
    uncertainty in gain diminishes when approaching the first resonance from below"), |δ_w| = 1
    at 2 kHz where the model stops fitting the data (fig. 4.1), rising to 40 dB (ρ = 10).
    """

    # source: assumed, not in the thesis — fig. 4.3 draws the weight without numbers (Table 4.3 depends on it);
    # each value read from the text as the class docstring says
    low_gain: float = 0.8  # δ₀: the 80 % gain change of fig. 4.2
    low_corner_hz: float = 250.0  # ω_l/2π: faded to ≈ 0.3 at the 704 Hz resonance (§4.2.2)
    high_crossover_hz: float = 2000.0  # ω_h/2π, |high part| = 1 there (the model leaves the data, fig. 4.1)
    high_ratio: float = 10.0  # ρ: the high part levels off at ρ² (40 dB) above ρ ω_h

    def validated(self) -> OverboundingWeight:
        """Return self, or raise ValueError naming the bad field."""
        for name in ("low_gain", "low_corner_hz", "high_crossover_hz", "high_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 (4.4), got {value}")
        return self

    def transfer_function(self) -> control.TransferFunction:
        """δ_w(s) as one transfer function."""
        self.validated()
        wl, wh, rho = TWO_PI * self.low_corner_hz, TWO_PI * self.high_crossover_hz, self.high_ratio
        low = control.tf([self.low_gain * wl], [1.0, wl])
        high = control.tf([1.0 / wh**2, 0.0, 0.0], np.polymul([1.0 / (rho * wh), 1.0], [1.0 / (rho * wh), 1.0]))
        return control.tf(low + high)


# ==============================================================================================
# repetitive control criteria (4.9)–(4.14), (4.22)
# ==============================================================================================
@dataclass(frozen=True)
class RCFrequencyData:
    """Q, R, W_T, T̄, S̄ (and optionally δ_w) on a grid, the ingredients of (4.8)–(4.22)."""

    omega: FloatArray
    q: ComplexArray
    r: ComplexArray
    wt: ComplexArray
    t_bar: ComplexArray
    s_bar: ComplexArray
    delta_w: ComplexArray | None


def default_rc_frequencies_hz(points: int = 4000) -> FloatArray:
    """Log grid 0.1 Hz – 50 kHz for the sup-norm criteria."""
    return np.logspace(-1, math.log10(SAMPLE_RATE_HZ / 2), points)


def rc_frequency_data(
    rc: RepetitiveParams,
    loop: ClosedLoopLTI | control.StateSpace,
    frequencies_hz: FloatArray | None = None,
    uncertainty: Any | None = None,
) -> RCFrequencyData:
    """Evaluate the RC filters and the PI loop's T̄, S̄ on a grid. `loop` is a ClosedLoopLTI or T̄."""
    f = frequencies_hz if frequencies_hz is not None else default_rc_frequencies_hz()
    t_sys = measured_complementary(loop) if isinstance(loop, ClosedLoopLTI) else loop
    t = modal_response(t_sys, f)
    w = TWO_PI * np.asarray(f, dtype=float)
    q, r, wt = filter_responses(rc, w)
    return RCFrequencyData(
        omega=w,
        q=q,
        r=r,
        wt=wt,
        t_bar=t,
        s_bar=1.0 - t,
        delta_w=None if uncertainty is None else frequency_response(uncertainty, f),
    )


def with_filters(data: RCFrequencyData, rc: RepetitiveParams) -> RCFrequencyData:
    """The same loop data with the RC filters of `rc` (cheap re-evaluation for tuning)."""
    q, r, wt = filter_responses(rc, data.omega)
    return replace(data, q=q, r=r, wt=wt)


def criterion_4_9(data: RCFrequencyData) -> float:
    """‖Q − T̄R‖∞ (4.9); < 1 is the nominal small-gain stability condition."""
    return float(np.max(np.abs(data.q - data.t_bar * data.r)))


def criterion_4_11(data: RCFrequencyData) -> float:
    """‖1 − W_T⁻¹T̄‖∞ (4.11), the Q-free criterion for choosing W_T."""
    return float(np.max(np.abs(1.0 - data.t_bar / data.wt)))


def closed_loop_weight(data: RCFrequencyData) -> FloatArray:
    """|δ̂_w(jω)| ≤ |S̄(jω) δ_w(jω)| (4.13): the over-bounding closed-loop weight."""
    if data.delta_w is None:
        raise ValueError("closed_loop_weight needs the open-loop weight δ_w (4.13)")
    return np.asarray(np.abs(data.s_bar * data.delta_w), dtype=float)


def robust_terms(data: RCFrequencyData) -> tuple[FloatArray, FloatArray]:
    """(|Q − T̄R|, |T̄ δ̂_w R|) per frequency: (4.14) holds where the first < 1 − the second."""
    lhs = np.abs(data.q - data.t_bar * data.r)
    rhs = np.abs(data.t_bar * data.r) * closed_loop_weight(data)  # |T̄ δ̂_w R| with (4.13)
    return np.asarray(lhs, dtype=float), np.asarray(rhs, dtype=float)


def wt_cost(data: RCFrequencyData) -> float:
    """J_T = sup_ω |Q − T̄R| + |T̄ δ̂_w R| (4.22); (4.14) holds iff J_T < 1."""
    lhs, rhs = robust_terms(data)
    return float(np.max(lhs + rhs))


def tune_wt(
    data: RCFrequencyData,
    base: RepetitiveParams,
    gains: Sequence[float] | None = None,
    cutoffs_hz: Sequence[float] | None = None,
) -> tuple[float, float, float]:
    """Minimiser (k_T*, f_T*, J_T*) of (4.22): grid over (k_T, f_T), refined by Nelder–Mead.

    The cost surface has a long, flat valley (fig. 4.10); the refined point is the valley's
    lowest point on this grid.
    """
    ks = np.asarray(gains if gains is not None else np.linspace(0.05, 1.0, 39))
    fs = np.asarray(cutoffs_hz if cutoffs_hz is not None else np.linspace(250.0, 1200.0, 39))

    def cost(k: float, f: float) -> float:
        if not (k > 0 and f > 0):
            return math.inf
        return wt_cost(with_filters(data, replace(base, wt_gain=float(k), wt_cutoff_hz=float(f))))

    grid = np.array([[cost(k, f) for f in fs] for k in ks])
    i, j = np.unravel_index(int(np.argmin(grid)), grid.shape)
    res = scipy.optimize.minimize(
        lambda x: cost(x[0], x[1]), np.array([ks[i], fs[j]]), method="Nelder-Mead",
        options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 1000},
    )
    if res.fun <= grid[i, j]:
        return float(res.x[0]), float(res.x[1]), float(res.fun)
    return float(ks[i]), float(fs[j]), float(grid[i, j])


# ==============================================================================================
# delay tuning (§4.4.2 "Tuning of the time-delay", Table 4.4)
# ==============================================================================================
def periodic_spectrum(one_period: FloatArray, period_s: float) -> tuple[FloatArray, FloatArray]:
    """(ω_k, one-sided power |c_k|² (×2 for k ≥ 1)) of a periodic signal from one period's samples."""
    x = np.asarray(one_period, dtype=float)
    n = x.shape[0]
    c = np.fft.rfft(x) / n
    power = np.abs(c) ** 2
    power[1:] *= 2.0
    if n % 2 == 0:
        power[-1] /= 2.0  # the Nyquist bin is its own mirror
    omega = TWO_PI * np.arange(c.shape[0]) / period_s
    return omega, power


def delay_tuning_cost(
    one_period: FloatArray, period_s: float, rc: RepetitiveParams
) -> Callable[[float], float]:
    """J(τ_δ) of §4.4.2: the RMS over one steady-state period of L⁻¹(Z̃(s, τ_δ)) * r,
    Z̃ = 1 − Q(s) e^{−(τ_p − τ_δ)s}.

    In steady state (m large) the filtered periodic reference is exactly its Fourier series
    through Z̃(jω_k) = 1 − Q(jω_k) e^{jω_k τ_δ} (e^{−jω_k τ_p} = 1), so by Parseval
    J(τ_δ)² = Σ_k |c_k|² |Z̃(jω_k)|². `one_period` holds one period of r on a uniform grid.
    """
    omega, power = periodic_spectrum(one_period, period_s)
    q = filter_responses(rc, omega)[0]

    def cost(tau_delta: float) -> float:
        z = 1.0 - q * np.exp(1j * omega * tau_delta)
        return float(math.sqrt(float(np.sum(power * np.abs(z) ** 2))))

    return cost


def optimal_delay_advance(
    one_period: FloatArray, period_s: float, rc: RepetitiveParams, search_s: tuple[float, float] | None = None
) -> tuple[float, float]:
    """(τ_δ*, J(τ_δ*)) minimising `delay_tuning_cost`. The search interval defaults to
    (0, min(τ_p, 4/ω_Q)) — past Q's group delay the cost only grows."""
    cost = delay_tuning_cost(one_period, period_s, rc)
    hi = min(period_s, 4.0 / (TWO_PI * rc.q_cutoff_hz)) if search_s is None else search_s[1]
    lo = 0.0 if search_s is None else search_s[0]
    grid = np.linspace(lo, hi, 201)
    values = np.array([cost(t) for t in grid])
    k = int(np.argmin(values))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    res = scipy.optimize.minimize_scalar(cost, bounds=(a, b), method="bounded", options={"xatol": 1e-13})
    return float(res.x), float(res.fun)


# ==============================================================================================
# noise with the RC block (fig. 4.14)
# ==============================================================================================
@dataclass(frozen=True)
class RCNoise:
    """RMS displacement noise from sensor noise, m (fig. 4.14 and the text around it)."""

    sigma_pi: float  # √S ‖T̄‖₂: modified PI alone
    sigma_rc: float  # √S ‖T‖₂ with the RC block at the given τ̃_p
    sigma_upper: float  # from the delay-independent upper bound of |T|
    sigma_lower: float  # from the lower bound
    sigma_sum_bound: float  # √S (‖T̄‖₂ + ‖QS̄‖₂)
    sigma_q: float  # √S ‖Q‖₂


def rc_noise(
    rc: RepetitiveParams,
    loop: ClosedLoopLTI,
    noise_density: float = SENSOR_NOISE_DENSITY,
    modified_delay_s: float = 1.0,
    max_frequency_hz: float = 30e3,
    points_per_comb: int = 64,
) -> RCNoise:
    """σ_w for −T̄ and −T with T = T̄(1 − (Q − R)e^{−τ̃s})/(1 − (Q − T̄R)e^{−τ̃s}), and the bounds

        |T̄| |1 − |Q − R|| / (1 + |Q − T̄R|) ≤ |T| ≤ |T̄| (1 + |Q − R|) / |1 − |Q − T̄R||.

    (The printed bounds lack the factor |T̄|, evidently lost in typesetting: without it the upper
    bound's RMS diverges with the grid, with it the 1.5/0.098 nm of the thesis follow.) |T|² is
    integrated on a linear grid with `points_per_comb` points per 1/τ̃ comb spacing, up to
    `max_frequency_hz` (T̄ and Q have rolled off by then); ‖G‖₂² = 2∫₀^∞ |G(j2πf)|² df.
    fig. 4.14 uses τ̃_p = 1 s.
    """
    t_sys = measured_complementary(loop)
    df = 1.0 / (modified_delay_s * points_per_comb)
    f: FloatArray = np.arange(1, int(max_frequency_hz / df) + 1, dtype=float) * df
    t = modal_response(t_sys, f)
    q, r, _ = filter_responses(rc, TWO_PI * f)
    e = np.exp(-1j * TWO_PI * f * modified_delay_s)
    t_rc = t * (1 - (q - r) * e) / (1 - (q - t * r) * e)
    a, b = np.abs(q - r), np.abs(q - t * r)
    upper = np.abs(t) * (1 + a) / np.abs(1 - b)
    lower = np.abs(t) * np.abs(1 - a) / (1 + b)

    def norm2(mag: FloatArray) -> float:
        return math.sqrt(2.0 * float(np.trapezoid(mag**2, f)))

    s = noise_density
    return RCNoise(
        sigma_pi=s * h2_norm(t_sys),
        sigma_rc=s * norm2(np.abs(t_rc)),
        sigma_upper=s * norm2(upper),
        sigma_lower=s * norm2(lower),
        sigma_sum_bound=s * (h2_norm(t_sys) + norm2(np.abs(q * (1 - t)))),
        sigma_q=s * h2_norm(control.ss(q_r_state_space(rc)[0, 0])),
    )
