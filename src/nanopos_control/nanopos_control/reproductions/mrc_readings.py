"""Table 3.8, MRC row: every plausible reading of §3.4.7 / Appendix E computed (issue 24 item 5).

The thesis prints BW 434 Hz, ‖N‖₂ 55.2, ‖D‖∞ 295×10⁻⁵ µm/V for MRC. Our loop (the Table 3.7 law
on the three-mode Table 3.1 stage, as for the other rows) gives 392 Hz, 64.0, 0.376 µm/V. This
module computes the same three measures for each reading of the thesis' text that could explain
the gap, and ranks them by a stated distance to the printed BW and ‖N‖₂.

The axes of the readings, each with the passage it rests on:

- design model the MRC inverts: `truncated` — (3.49)–(3.50), "the displacement model … is
  truncated to only include the dominant piston mode" (n_p = 7); `full` — the three-mode (3.2)
  with Table 3.1 (Z_p of degree 4, n_p = 11, Λ = Λ_0 of degree 10 on the Butterworth pattern of
  radius ω_l, W_m still the seventh-order Butterworth: relative degree n* = 7 as (E) requires).
- plant Table 3.8 is evaluated on: `full` — (3.53) G_p = G_w, G_w of (3.2) as for every other row;
  `truncated` — the "nominal frequency responses" of fig. 3.16f read as the design model (3.49).
- where d_u enters for ‖D‖∞: `u_a` — (3.1) f_a = e_a(u_a + d_u), at the actuator, after W_r, as
  (3.11)–(3.12) with C = C̃W_r of (3.54); `u` — at the DAC output, before W_r (fig. 3.3 puts the
  reconstruction filter between u and the actuator).
- output of T for the bandwidth of E: `w` — (3.8), (3.53): y_p = w; `y_m` — App. E's y_p, the
  output of G̃_p (3.50), i.e. after W_a, where the design makes T = W_m exactly.
- the cut-offs (ω_c, ω_m, ω_l): Table 3.7 as printed, and its other five assignments of the
  three printed numbers (a transposition in Table 3.7).
- the order of W_m: seventh-order (§3.4.7, "seventh-order Butterworth"; App. E: p_m = n_p, n*_m = n*).
  Orders 1–3 are not readings: with n_p = 7 the Bézout identity (E.6) has no solution (Λ R_p is
  of degree 13, Z_p Λ_0 R_m of degree 6 + k), which `reference_order_admissible` shows by solving.

Distance of a reading to the thesis: √(ln²(BW/434) + ln²(‖N‖₂/55.2)). ‖D‖∞ is left out of it
because its printed value is the one in question (ranking by it would assume the answer).
"""
from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from nanopos_control.analysis.closed_loop import balanced
from nanopos_control.analysis.measures import (
    bandwidth_hz,
    default_frequencies_hz,
    frequency_response,
    h2_norm,
    hinf_norm,
)
from nanopos_control.laws.model_reference import (
    PLANT_ORDER,
    ModelReferenceControl,
    ModelReferenceDesign,
    ModelReferenceParams,
    augmented_plant_polynomials,
    butterworth_polynomial,
    sylvester_system,
    truncated_dominant_mode,
)

PRESET = "table_3_1"
FS = 100e3
TWO_PI = 2.0 * math.pi
UM = 1e-6
TABLE_3_7_HZ = (3000.0, 2000.0, 2250.0)  # (ω_c, ω_m, ω_l)/2π, Table 3.7
THESIS_BW_HZ, THESIS_N2, THESIS_DINF = 434.0, 55.2, 295e-5 * UM  # Table 3.8, MRC row (m/V)
Mode = tuple[float, float, float]  # (β_i m s⁻² V⁻¹, ζ_i, ω_i rad/s) of (3.2)


@dataclass(frozen=True)
class Reading:
    """One reading of §3.4.7 / App. E (see the module docstring for the passages)."""

    design_model: str  # "truncated" (3.49) or "full" (3.2)
    evaluation_plant: str  # "full" (3.53) or "truncated" (3.49)
    disturbance_at: str  # "u_a" (3.1) or "u" (before W_r)
    tracking_output: str  # "w" (3.8)/(3.53) or "y_m" (App. E's y_p)
    cutoffs_hz: tuple[float, float, float] = TABLE_3_7_HZ  # (f_c, f_m, f_l)

    @property
    def label(self) -> str:
        fc, fm, fl = self.cutoffs_hz
        cut = "" if self.cutoffs_hz == TABLE_3_7_HZ else f", f_c/f_m/f_l {fc:g}/{fm:g}/{fl:g} Hz"
        return (f"design {self.design_model}, on {self.evaluation_plant}, d_u at {self.disturbance_at}, "
                f"T at {self.tracking_output}{cut}")


BASELINE = Reading("truncated", "full", "u_a", "w")  # the loop every other Table 3.8 row is measured on


@dataclass(frozen=True)
class ReadingResult:
    """BW (Hz), ‖N‖₂ (√Hz) and ‖D‖∞ (m/V) of one reading, and its distance to the thesis."""

    reading: Reading
    bandwidth_hz: float
    h2_noise: float
    hinf_disturbance: float
    stable: bool

    @property
    def distance(self) -> float:
        return reading_distance(self.bandwidth_hz, self.h2_noise)


def reading_distance(bandwidth: float, h2: float) -> float:
    """√(ln²(BW/434 Hz) + ln²(‖N‖₂/55.2)); inf for a non-finite measure (an unstable reading)."""
    if not (math.isfinite(bandwidth) and math.isfinite(h2) and bandwidth > 0 and h2 > 0):
        return math.inf
    return math.hypot(math.log(bandwidth / THESIS_BW_HZ), math.log(h2 / THESIS_N2))


def stage_modes() -> list[Mode]:
    """(β_i, ζ_i, ω_i) of the Table 3.1 stage preset (3.2)."""
    from nanopos_plant.models.presets import get_preset

    return [(m.gain, m.damping, m.natural_frequency) for m in get_preset(PRESET).model.modes]


def truncated_model(modes: Sequence[Mode]) -> list[Mode]:
    """The one mode of (3.49) in the (β, ζ, ω) form: b_0 = G_d(0) ω_2², dominant mode i = 2."""

    class _M:
        def __init__(self, m: Mode) -> None:
            self.gain, self.damping, self.natural_frequency = m

    b0, a1, a0 = truncated_dominant_mode([_M(m) for m in modes], 1)
    w = math.sqrt(a0)
    return [(b0, a1 / (2.0 * w), w)]


def reference_order_admissible(order: int, cutoffs_hz: tuple[float, float, float] = TABLE_3_7_HZ) -> str:
    """"" if (E.6) can be solved with a W_m of `order` on the truncated plant (3.50), else the reason."""
    fc, fm, fl = (TWO_PI * f for f in cutoffs_hz)
    _, r_p = augmented_plant_polynomials(1.0, 0.1, 1.0, fc, fm)  # any plant: only the degrees matter
    try:
        sylvester_system(1.0, r_p, butterworth_polynomial(PLANT_ORDER - 1, fl / fm), butterworth_polynomial(order, 1.0))
    except ValueError as err:
        return str(err)
    return ""


def full_model_design(modes: Sequence[Mode], cutoffs_hz: tuple[float, float, float]) -> ModelReferenceDesign:
    """MRC (E.5)–(E.6) for G̃_p = (1/s) G_w W_r W_a with the whole (3.2) as G_w (Z_p ≠ 1).

    Written in s' = s/ω_m like laws/model_reference.py: n_p = 1 + 2·len(modes) + 4, Λ = Λ_0 of
    degree n_p − 1 (Butterworth pattern of radius ω_l), W_m the seventh-order Butterworth at ω_m
    (Z_m = 1, relative degree 7 = n*). The law is `ModelReferenceDesign`'s, so its realisation
    (integrator in the feed-forward filter, (3.51)–(3.52)) is the same as the default law's.
    """
    fc, fm, fl = (TWO_PI * f for f in cutoffs_hz)
    w = fm
    dens = [np.array([1.0, 2.0 * z * om / w, (om / w) ** 2]) for _, z, om in modes]
    num = np.zeros(1)
    for i, (beta, _, _) in enumerate(modes):  # Σ β_i ∏_{j≠i} d_j, in s'
        term = np.array([beta / w**2])
        for j, d in enumerate(dens):
            if j != i:
                term = np.polymul(term, d)
        num = np.polyadd(num, term)
    wc = fc / w
    filt = np.array([1.0, math.sqrt(2.0) * wc, wc**2])  # (6.2)/(3.45) in s'
    r_p = np.array([1.0, 0.0])
    for d in (*dens, filt, filt):
        r_p = np.polymul(r_p, d)
    k_p = float(num[0]) * wc**4 / w  # leading coefficient; 1/w from 1/s = (1/w)(1/s')
    z_p = num / num[0]
    n_p = r_p.size - 1
    lam = butterworth_polynomial(n_p - 1, fl / w)
    r_m = butterworth_polynomial(PLANT_ORDER, 1.0)  # W_m = 1/R_m(s'), unit DC gain
    s, p = sylvester_system(k_p, r_p, lam, r_m, plant_num=z_p)
    theta = np.asarray(np.linalg.solve(s, p), dtype=np.float64)  # (E.6)
    n = n_p - 1
    return ModelReferenceDesign(frequency_scale=w, theta1=theta[:n], theta2=theta[n:2 * n], theta3=float(theta[2 * n]),
                                c0=1.0 / k_p, lambda_poly=lam, sylvester_condition=float(np.linalg.cond(s)))


def controller(reading: Reading, modes: Sequence[Mode]) -> control.StateSpace:
    """The MRC law [r, y_m] → u of the reading (the default law for the truncated design)."""
    fc, fm, fl = reading.cutoffs_hz
    if reading.design_model == "truncated":
        (b0, z, w0), = truncated_model(modes)
        law = ModelReferenceControl(ModelReferenceParams(b0, 2.0 * z * w0, w0**2, fc, fm, fl), FS)
        return control.ss(law.controller_lti())
    if reading.design_model == "full":
        return full_model_design(modes, reading.cutoffs_hz).controller_state_space()
    raise ValueError(f"unknown design model {reading.design_model!r} (truncated or full)")


def evaluation_plant(reading: Reading, modes: Sequence[Mode]) -> control.StateSpace:
    """[u, d_u, n_y] → [w, y_m]: W_r, G_w (3.2) or (3.49), W_a; y_m = W_a(w + n_y) (fig. 3.3).

    Without amplifier and sensor bandwidths, as the other Table 3.8 rows (`include_instrumentation=False`).
    """
    used = truncated_model(modes) if reading.evaluation_plant == "truncated" else list(modes)
    if reading.evaluation_plant not in ("full", "truncated"):
        raise ValueError(f"unknown evaluation plant {reading.evaluation_plant!r} (full or truncated)")
    wc = TWO_PI * reading.cutoffs_hz[0]
    filt = control.tf([wc**2], [1.0, math.sqrt(2.0) * wc, wc**2])
    g_w = sum((control.tf([b], [1.0, 2.0 * z * om, om**2]) for b, z, om in used), control.tf([0.0], [1.0]))
    w_r = control.ss(filt, inputs=["u"], outputs=["u_r"], name="W_r")
    w_a = control.ss(filt, inputs=["w_n"], outputs=["y_m"], name="W_a")
    g = control.ss(g_w, inputs=["u_g"], outputs=["w"], name="G_w")
    if reading.disturbance_at == "u_a":
        join_u = control.summing_junction(inputs=["u_r", "d_u"], output="u_g")
        blocks: list[Any] = [w_r, join_u]
    elif reading.disturbance_at == "u":
        join_u = control.summing_junction(inputs=["u", "d_u"], output="u_d")
        w_r = control.ss(filt, inputs=["u_d"], outputs=["u_g"], name="W_r")
        blocks = [join_u, w_r]
    else:
        raise ValueError(f"unknown disturbance entry {reading.disturbance_at!r} (u_a or u)")
    join_n = control.summing_junction(inputs=["w", "n_y"], output="w_n")
    return control.interconnect([*blocks, g, join_n, w_a], inplist=["u", "d_u", "n_y"], outlist=["w", "y_m"],
                                inputs=["u", "d_u", "n_y"], outputs=["w", "y_m"])


def closed_loop(reading: Reading, modes: Sequence[Mode]) -> control.StateSpace:
    """[r, d_u, n_y] → [w, y_m] with u = law(r, y_m) (3.6); balanced for accurate evaluation."""
    k = controller(reading, modes)
    k = control.ss(k.A, k.B, k.C, k.D, inputs=["r", "y_m"], outputs=["u"], name="K")
    p = evaluation_plant(reading, modes)
    p = control.ss(p.A, p.B, p.C, p.D, inputs=["u", "d_u", "n_y"], outputs=["w", "y_m"], name="P")
    loop = control.interconnect([k, p], inplist=["r", "d_u", "n_y"], outlist=["w", "y_m"],
                                inputs=["r", "d_u", "n_y"], outputs=["w", "y_m"])
    return balanced(control.ss(loop))


def measure(reading: Reading, modes: Sequence[Mode] | None = None) -> ReadingResult:
    """BW of E = 1 − T (T at w or y_m), ‖N‖₂ from n_y to w, ‖D‖∞ from d_u to w (python-control)."""
    used = stage_modes() if modes is None else modes
    loop = closed_loop(reading, used)
    stable = bool(np.max(np.linalg.eigvals(np.asarray(loop.A)).real) < 0)
    if not stable:
        return ReadingResult(reading, math.nan, math.inf, math.inf, False)
    out = 0 if reading.tracking_output == "w" else 1
    error = control.ss([], [], [], [[1.0]]) - control.ss(loop[out, 0])
    f = default_frequencies_hz(FS)
    return ReadingResult(reading, bandwidth_hz(error, f), h2_norm(control.ss(loop[0, 2])),
                         hinf_norm(control.ss(loop[0, 1]), f), True)


def readings() -> list[Reading]:
    """The full factorial of the four binary axes at Table 3.7, and the five other cut-off
    assignments on the baseline loop (truncated design on the full stage, d_u at u_a, T at w)."""
    out = [Reading(d, e, du, t) for d, e, du, t in itertools.product(
        ("truncated", "full"), ("full", "truncated"), ("u_a", "u"), ("w", "y_m"))]
    for fc, fm, fl in itertools.permutations(TABLE_3_7_HZ):
        if (fc, fm, fl) != TABLE_3_7_HZ:
            out.append(Reading("truncated", "full", "u_a", "w", (fc, fm, fl)))
    return out


def all_results(modes: Sequence[Mode] | None = None) -> list[ReadingResult]:
    """Every reading measured (about 20 closed loops; a few seconds)."""
    used = stage_modes() if modes is None else modes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [measure(r, used) for r in readings()]


def closest(results: Sequence[ReadingResult]) -> ReadingResult:
    """The stable reading of least `distance` (ties: the earlier, i.e. the one nearer the text)."""
    return min(results, key=lambda r: r.distance)


@dataclass(frozen=True)
class DisturbanceArgument:
    """Numbers behind the conclusion on the printed ‖D‖∞ = 295×10⁻⁵ µm/V (all m/V, Hz)."""

    static_compliance: float  # |G_w(0)| of (3.2)
    half_band_hz: float  # highest f with |G_w(j2πf)| ≥ 2·δ: there |S_I| ≤ ½, i.e. |L_I| ≥ 1, is needed
    loop_crossover_hz: float  # highest f with |L_I| ≥ 1 in the baseline loop
    smallest_reading: float  # least ‖D‖∞ over the stable readings
    nearest_to_e3: tuple[float, str]  # (relative difference, label) of the reading nearest 295×10⁻³
    nearest_to_e4: tuple[float, str]  # … nearest 295×10⁻⁴


def disturbance_argument(results: Sequence[ReadingResult], modes: Sequence[Mode] | None = None) -> DisturbanceArgument:
    """Whether a loop with BW ≈ 434 Hz can have ‖D‖∞ = 2.95 nm/V on the Table 3.1 stage.

    D = G_w S_I (3.12): wherever |G_w| ≥ 2δ (δ the printed ‖D‖∞), ‖D‖∞ ≤ δ needs |S_I| ≤ ½ and
    so |L_I| ≥ 1. The band where that holds is compared with the loop-gain crossover of our loop.
    """
    used = stage_modes() if modes is None else modes
    f = np.logspace(0.0, math.log10(FS / 2.0), 6000)
    s = 1j * TWO_PI * f
    g_w = sum(b / (s**2 + 2.0 * z * om * s + om**2) for b, z, om in used)
    half = f[np.abs(g_w) >= 2.0 * THESIS_DINF]
    k = controller(BASELINE, used)
    wc = TWO_PI * BASELINE.cutoffs_hz[0]
    filt = wc**2 / (s**2 + math.sqrt(2.0) * wc * s + wc**2)
    loop_gain = -frequency_response(control.ss(k[0, 1]), f) * filt * g_w * filt  # law adds its own sign
    crossing = f[np.abs(loop_gain) >= 1.0]
    stable = [r for r in results if r.stable]

    def nearest(target: float) -> tuple[float, str]:
        best = min(stable, key=lambda r: abs(r.hinf_disturbance / target - 1.0))
        return best.hinf_disturbance / target - 1.0, best.reading.label

    return DisturbanceArgument(
        static_compliance=float(sum(b / om**2 for b, _, om in used)),
        half_band_hz=float(half.max()) if half.size else 0.0,
        loop_crossover_hz=float(crossing.max()) if crossing.size else 0.0,
        smallest_reading=min(r.hinf_disturbance for r in stable),
        nearest_to_e3=nearest(295e-3 * UM),
        nearest_to_e4=nearest(295e-4 * UM),
    )


def table_text(results: Sequence[ReadingResult]) -> str:
    """The readings as one line each: BW Hz, ‖N‖₂, ‖D‖∞ µm/V, distance (for the record's note)."""
    rows = []
    for r in sorted(results, key=lambda x: x.distance):
        if r.stable:
            rows.append(f"[{r.reading.label}: BW {r.bandwidth_hz:.0f} Hz, ‖N‖₂ {r.h2_noise:.1f}, "
                        f"‖D‖∞ {r.hinf_disturbance / UM:.3g} µm/V, distance {r.distance:.3f}]")
        else:
            rows.append(f"[{r.reading.label}: unstable]")
    return "; ".join(rows)


def cutoff_fit(modes: Sequence[Mode] | None = None,
               model_cutoffs_hz: Sequence[float] = (2000.0, 2100.0, 2200.0, 2300.0, 2400.0),
               observer_cutoffs_hz: Sequence[float] = (2000.0, 2250.0, 2500.0)) -> ReadingResult:
    """Not a reading but a diagnostic: the (f_m, f_l) on a grid (f_c = 3000 Hz, baseline loop)
    whose BW and ‖N‖₂ come nearest the thesis' — to see what ‖D‖∞ such a loop has."""
    used = stage_modes() if modes is None else modes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = [measure(Reading("truncated", "full", "u_a", "w", (TABLE_3_7_HZ[0], fm, fl)), used)
                   for fm in model_cutoffs_hz for fl in observer_cutoffs_hz]
    return closest(results)
