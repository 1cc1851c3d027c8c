"""Performance and robustness measures of §3.3 for a closed loop (fig. 3.7).

Definitions (thesis §3.3.1–3.3.2), all continuous-time, SI units:

- bandwidth of E(s): the frequency where |E(jω)| first crosses −3 dB (|E| = 1/√2) from below,
  Hz. E(0) = 0 for every law with integral action, so |E| starts below the line.
- ‖N‖₂: H2 norm of N(s) from the displacement-sensor noise n_w (m) to w (m),
  (1/2π ∫|N(jω)|² dω)^½, unit √Hz (N is m/m); it is the RMS displacement for unit-intensity
  white sensor noise, σ_d² = ‖N‖₂² σ_n². Unit-free of the thesis' µm, so Table 3.8's numbers
  compare directly.
- ‖D‖∞: peak gain of D(s) from d_u (V) to w (m), m/V (Table 3.8 prints µm/V: ×1e-6).
- γ_s (3.13): sup_ω Σ_i |S_I L_i δ_i| for multiplicative weights δ_i on the measured
  channels, L_i the channel's part of the loop gain; 1/γ_s is the robustness margin.
- J (3.14): ‖1 − |T(jω)|‖₂, the Euclidean norm over a frequency grid (the thesis does not
  state its grid; `flatness_cost` takes it as an argument).
- gain and phase margins of the loop broken at the controller output.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias

import control
import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import NDArray

from nanopos_control.analysis.closed_loop import ClosedLoopLTI, close_loop

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
MINUS_3_DB = 1.0 / math.sqrt(2.0)  # |E| at the bandwidth: half the error power (§3.3.1)

Weight: TypeAlias = Any  # an LTI system (control.StateSpace/TransferFunction) or a function ω ↦ δ(jω)


def default_frequencies_hz(sample_rate_hz: float | None = None, points: int = 1500) -> FloatArray:
    """Log-spaced grid from 1 Hz to the Nyquist frequency (50 kHz when the rate is unknown)."""
    top = (sample_rate_hz or 100e3) / 2.0
    return np.logspace(0.0, math.log10(top), points)


def frequency_response(sys: Any, frequencies_hz: Sequence[float] | FloatArray) -> ComplexArray:
    """SISO G(j2πf) on the grid (python-control evaluation)."""
    omega = 2.0 * math.pi * np.asarray(frequencies_hz, dtype=float)
    resp = control.frequency_response(sys, omega)
    return np.asarray(resp.complex, dtype=complex).reshape(-1)


def is_stable(sys: control.StateSpace) -> bool:
    """All poles strictly in the open left half-plane."""
    a = np.asarray(sys.A)
    return a.size == 0 or bool(np.max(np.linalg.eigvals(a).real) < 0)


def h2_norm(sys: control.StateSpace) -> float:
    """H2 norm of a stable, strictly proper system from the controllability Gramian.

    The realisation is first diagonally balanced (`scipy.linalg.matrix_balance`): closed loops
    in SI units mix states of ~1e-8 m with gains of ~1e14, and an unbalanced Lyapunov solve
    returns nonsense (10× too large for the PPF loop of Table 3.2). Then A P + P Aᵀ + B Bᵀ = 0
    is solved (scipy) and √trace(C P Cᵀ) returned. This avoids `control.norm(sys, 2)`, which
    can report inf for closed loops with cancelled stable modes. Returns inf for an unstable
    system or a non-zero feedthrough.
    """
    sys = control.ss(sys)
    if not is_stable(sys):
        return math.inf
    if np.any(np.asarray(sys.D) != 0):
        return math.inf
    a, b, c = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    a = a * (1.0 / scale)[:, None] * scale[None, :]  # T⁻¹ A T with T = diag(scale)
    b = b / scale[:, None]
    c = c * scale[None, :]
    gram = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
    return float(math.sqrt(max(float(np.trace(c @ gram @ c.T)), 0.0)))


def hinf_norm(sys: control.StateSpace, frequencies_hz: FloatArray | None = None) -> float:
    """H∞ norm (peak gain) of a stable SISO system; inf when unstable.

    Uses python-control's `norm(sys, inf)` (slycot ab13dd); if that fails, the peak over a
    dense grid refined by a bounded scalar search.
    """
    sys = control.ss(sys)
    if not is_stable(sys):
        return math.inf
    try:
        return float(control.norm(sys, np.inf))
    except Exception:  # pragma: no cover - slycot missing or refusing a realisation
        f = frequencies_hz if frequencies_hz is not None else default_frequencies_hz(points=4000)
        mag = np.abs(frequency_response(sys, f))
        k = int(np.argmax(mag))
        lo, hi = f[max(k - 1, 0)], f[min(k + 1, len(f) - 1)]
        res = scipy.optimize.minimize_scalar(
            lambda x: -abs(frequency_response(sys, [x])[0]), bounds=(lo, hi), method="bounded"
        )
        return float(max(mag[k], -res.fun))


def bandwidth_hz(error_map: control.StateSpace, frequencies_hz: FloatArray | None = None) -> float:
    """First frequency where |E(jω)| crosses −3 dB from below (§3.3.1), Hz; nan if it never does.

    Located on the grid, then refined by a root search between the bracketing grid points.
    """
    f = frequencies_hz if frequencies_hz is not None else default_frequencies_hz()
    mag = np.abs(frequency_response(error_map, f))
    above = mag >= MINUS_3_DB
    if not np.any(above):
        return math.nan
    k = int(np.argmax(above))
    if k == 0:
        return math.nan  # already above the line at the lowest frequency: no crossing from below

    def excess(x: float) -> float:
        return abs(frequency_response(error_map, [x])[0]) - MINUS_3_DB

    return float(scipy.optimize.brentq(excess, f[k - 1], f[k], xtol=1e-9 * f[k]))


def flatness_cost(complementary: control.StateSpace | ComplexArray, frequencies_hz: FloatArray) -> float:
    """J = ‖1 − |T(jω)|‖₂ of (3.14): the Euclidean norm of 1 − |T| over `frequencies_hz`."""
    t = (
        complementary
        if isinstance(complementary, np.ndarray)
        else frequency_response(complementary, frequencies_hz)
    )
    return float(np.linalg.norm(1.0 - np.abs(t)))  # (3.14)


def margin_frequencies_hz(points: int = 6000) -> FloatArray:
    """Dense grid for margins: 0.1 Hz to 1 MHz (the continuous loop extends past fs/2)."""
    return np.logspace(-1.0, 6.0, points)


def margins(loop_gain: control.StateSpace, frequencies_hz: FloatArray | None = None) -> tuple[float, float]:
    """(gain margin in dB, phase margin in degrees) of L(s) (negative-feedback convention).

    Evaluated on a dense frequency grid (python-control `stability_margins` on the frequency
    response; the state-space route converts to a transfer function, which is numerically
    useless for these 10–20-state SI-scaled loops). inf where the loop never crosses the
    corresponding line. The gain margin is python-control's (smallest over the phase
    crossings); the phase margin is the smallest angular distance to −1 over all gain
    crossings, 180° − |∠L(jω_c)| with ∠L in (−180°, 180°] — always ≥ 0, read it with `stable`.
    """
    f = frequencies_hz if frequencies_hz is not None else margin_frequencies_hz()
    frd = control.frequency_response(loop_gain, 2.0 * math.pi * f)
    gm, _, _, _, _, _ = control.stability_margins(frd)
    gm_db = 20.0 * math.log10(gm) if gm is not None and np.isfinite(gm) and gm > 0 else math.inf
    resp = np.asarray(frd.complex, dtype=complex).reshape(-1)
    mag = np.abs(resp)
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    pm_deg = math.inf
    for k in cross:
        # interpolate the crossing in log-magnitude, then the phase distance to −1: 180° − |∠L|
        t = -math.log(mag[k]) / (math.log(mag[k + 1]) - math.log(mag[k]))
        z = resp[k] * (resp[k + 1] / resp[k]) ** t
        pm_deg = min(pm_deg, 180.0 - abs(math.degrees(float(np.angle(z)))))
    return gm_db, pm_deg


def _weight_response(weight: Weight, omega: FloatArray) -> ComplexArray:
    if callable(weight) and not isinstance(weight, control.LTI):
        return np.asarray(weight(omega), dtype=np.complex128).reshape(-1)
    resp = control.frequency_response(weight, omega)
    return np.asarray(resp.complex, dtype=complex).reshape(-1)


def robust_stability_gamma(
    loop: ClosedLoopLTI, weights: Mapping[str, Weight], frequencies_hz: FloatArray | None = None
) -> float:
    """γ_s of (3.13): sup_ω Σ_i |S_I(jω) L_i(jω) δ_i(jω)|, for multiplicative weights δ_i.

    `weights` maps measured channels of the law (e.g. "displacement", "force_voltage") to the
    weight δ_i (an LTI system or a function of ω in rad/s); channels without a weight are
    taken as exactly known. L_i is the channel's part of the loop gain at the controller output,
    which for a single actuator equals S_I G_i C_i F_i of (3.13). Robust stability holds if
    γ_s ≤ 1; 1/γ_s is the tolerated scaling of the uncertainty.
    """
    unknown = [c for c in weights if c not in loop.law_channels]
    if unknown:
        raise ValueError(f"uncertainty weights for channels {unknown} the law does not use")
    f = frequencies_hz if frequencies_hz is not None else default_frequencies_hz(loop.plant.sample_rate_hz)
    omega = 2.0 * math.pi * f
    parts = loop.loop_contributions(omega)
    total = sum(parts.values())
    s_i = 1.0 / (1.0 + total)  # (3.11)
    acc = np.zeros_like(omega)
    for channel, weight in weights.items():
        acc = acc + np.abs(s_i * parts[channel] * _weight_response(weight, omega))  # (3.13)
    return float(np.max(acc))


def uncertainty_weight(low: float, high: float, crossover_hz: float) -> control.TransferFunction:
    """First-order multiplicative weight δ(s) = (τs + low)/((τ/high)s + 1), τ = 1/(2π f_x).

    |δ| is `low` at DC, reaches 1 near `crossover_hz` and tends to `high` at high frequency:
    the usual shape of a measured multiplicative uncertainty (figs. 3.4b–3.6b).
    """
    if not (0 <= low < 1 < high):
        raise ValueError(f"need 0 <= low < 1 < high for an uncertainty weight, got low={low}, high={high}")
    tau = 1.0 / (2.0 * math.pi * crossover_hz)
    return control.tf([tau, low], [tau / high, 1.0])


@dataclass(frozen=True)
class LoopMeasures:
    """The §3.3 measures of one law on one stage (SI units; see the module docstring)."""

    bandwidth_hz: float  # first −3 dB crossing of |E| from below, Hz
    h2_noise: float  # ‖N‖₂ from displacement-sensor noise to w, √Hz (m/m)
    hinf_disturbance: float  # ‖D‖∞ from d_u to w, m/V
    gain_margin_db: float  # of L at the controller output, dB
    phase_margin_deg: float  # degrees
    stable: bool  # all closed-loop poles in the open left half-plane
    closed_loop_poles: tuple[complex, ...]  # rad/s
    max_pole_real: float  # largest real part of the closed-loop poles, rad/s
    peak_t_db: float  # max |T(jω)| over the grid, dB (flatness)
    flatness_cost: float  # J of (3.14) on the grid
    gamma_s: float | None  # (3.13) for the given weights; None without weights

    def as_json(self) -> dict[str, Any]:
        """The scalar measures as plain JSON values (SI; the poles are left to the caller)."""
        return {"bandwidth_hz": self.bandwidth_hz, "h2_noise": self.h2_noise,
                "hinf_disturbance": self.hinf_disturbance, "gain_margin_db": self.gain_margin_db,
                "phase_margin_deg": self.phase_margin_deg, "stable": self.stable,
                "max_pole_real": self.max_pole_real, "peak_t_db": self.peak_t_db, "gamma_s": self.gamma_s}

    @property
    def inverse_gamma_s(self) -> float | None:
        """1/γ_s, the robustness measure of Table 3.8."""
        return None if self.gamma_s is None else (math.inf if self.gamma_s == 0 else 1.0 / self.gamma_s)


def loop_measures(
    law: Any,
    plant: Any,
    *,
    uncertainty: Mapping[str, Weight] | None = None,
    frequencies_hz: FloatArray | None = None,
) -> LoopMeasures:
    """All §3.3 measures (SI: Hz, √Hz, m/V, dB, deg, rad/s) of `law` closed around `plant`.

    `law`: a law object with `controller_lti()` and `measurement_channels` (see `close_loop`) or an
    already closed `ClosedLoopLTI`; `plant`: any form of `closed_loop.resolve_plant` (preset name,
    StagePreset, stage file, python-control system V → m or plant file, LoopPlant).

    For an unstable loop the norms are inf and the bandwidth nan, so callers can rank loops
    without special cases.
    """
    loop = law if isinstance(law, ClosedLoopLTI) else close_loop(law, plant)
    f = frequencies_hz if frequencies_hz is not None else default_frequencies_hz(loop.plant.sample_rate_hz)
    poles = loop.poles()
    max_real = float(np.max(poles.real)) if poles.size else -math.inf
    stable = max_real < 0
    t_resp = frequency_response(loop.T, f)
    if stable:
        bw = bandwidth_hz(loop.E, f)
        n2 = h2_norm(loop.N("displacement")) if "displacement" in loop.plant.channels else math.nan
        dinf = hinf_norm(loop.D, f)
        gamma = robust_stability_gamma(loop, uncertainty, f) if uncertainty else None
    else:
        bw, n2, dinf = math.nan, math.inf, math.inf
        gamma = math.inf if uncertainty else None
    gm_db, pm_deg = margins(loop.loop_gain)
    return LoopMeasures(
        bandwidth_hz=bw,
        h2_noise=n2,
        hinf_disturbance=dinf,
        gain_margin_db=gm_db,
        phase_margin_deg=pm_deg,
        stable=stable,
        closed_loop_poles=tuple(complex(p) for p in poles),
        max_pole_real=max_real,
        peak_t_db=float(20.0 * np.log10(np.max(np.abs(t_resp)))),
        flatness_cost=flatness_cost(t_resp, f),
        gamma_s=gamma,
    )


def check_closed_loop(law: Any, plant: Any) -> tuple[bool, complex]:
    """(stable, worst pole) of `law` on `plant`: the pole with the largest real part, rad/s. `law`
    and `plant` as for `loop_measures`.

    Cheap enough for a parameter-change callback (one interconnection and one eigenvalue
    problem); use `instability_reason` for the message a node returns.
    """
    poles = close_loop(law, plant).poles()
    if poles.size == 0:
        return True, complex(-math.inf)
    worst = complex(poles[int(np.argmax(poles.real))])
    return bool(worst.real < 0), worst


def instability_reason(law: Any, plant: Any, changed: str | Sequence[str] | None = None, *,
                       values: Mapping[str, Any] | None = None, plant_name: str | None = None,
                       loop: str = "loop") -> str | None:
    """None if the loop is stable, else e.g. "integral_gain 9e+10 makes the loop on table_3_1
    unstable: closed-loop pole at +12 rad/s (±2.3e+04j rad/s)" — the one message of the suite for
    a destabilising change (controllers, the RC node's inner loop, the stage's change gate).

    `changed` names the parameter(s) being set, whose values are read from `values` if given
    (a node's parameter values), else from `law.params`; `plant_name` adds " on <plant_name>";
    `loop` names the loop ("inner di loop")."""
    stable, worst = check_closed_loop(law, plant)
    if stable:
        return None
    names = [changed] if isinstance(changed, str) else list(changed or ())
    if values is not None:
        shown = {name: values[name] for name in names}
    elif hasattr(law, "params"):
        shown = {name: getattr(law.params, name) for name in names}
    else:
        shown = {}
    what, verb = changed_phrase(shown)
    on = f" on {plant_name}" if plant_name else ""
    imag = f" (±{abs(worst.imag):.3g}j rad/s)" if abs(worst.imag) > 0 else ""
    return f"{what} {verb} the {loop}{on} unstable: closed-loop pole at {worst.real:+.3g} rad/s{imag}"


def changed_phrase(changed: Mapping[str, Any]) -> tuple[str, str]:
    """("integral_gain 9e+12", "makes") for the changed parameters → new values, ("these
    parameters", "make") for none: the subject of every rejection message."""
    if not changed:
        return "these parameters", "make"
    what = ", ".join(f"{name} {_shown(value)}" for name, value in changed.items())
    return what, "makes" if len(changed) == 1 else "make"


def _shown(value: Any) -> str:
    """A parameter value in a message: floats in %g, anything else (an int, a bool, a name) as it is."""
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
