"""The designed loop in one figure (issue 23 item 2): what a control engineer looks at before
running a law on the stage.

- Bode magnitude of the loop gain L (broken at the controller output), T (r → w, (3.8)),
  E = 1 − T (the sensitivity, r → ε, (3.10)) and N (sensor noise → w, (3.9)), with the bandwidth
  of E (its first −3 dB crossing, §3.3.1), peak |T| and ‖N‖₂ marked; their phases below;
- |D(jω)| (d_u → w, (3.12), m/V) with ‖D‖∞ marked;
- the Nyquist plot of L with the −1 point, the unit circle and the gain and phase margins;
- the closed-loop poles (rad/s), the stability boundary drawn.

Frequencies from 1 Hz to fs/2 (`measures.default_frequencies_hz`). Numbers use 3–4 significant
digits. Matplotlib (Agg) only here: importing this module is what the CLI's `--plot` costs.
"""
from __future__ import annotations

import math
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from nanopos_control.analysis.closed_loop import ClosedLoopLTI, close_loop  # noqa: E402
from nanopos_control.analysis.measures import (  # noqa: E402
    MINUS_3_DB,
    LoopMeasures,
    default_frequencies_hz,
    frequency_response,
    loop_measures,
)

COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


def _text(value: float | None, unit: str = "", digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if math.isinf(value):
        return "inf"
    return f"{value:.{digits}g}{(' ' + unit) if unit else ''}"


def loop_responses(loop: ClosedLoopLTI, frequencies_hz: np.ndarray) -> dict[str, np.ndarray]:
    """L, T, E, N (if the plant models displacement-sensor noise) and D on the grid (complex)."""
    out = {"L": frequency_response(loop.loop_gain, frequencies_hz),
           "T": frequency_response(loop.T, frequencies_hz),
           "E": frequency_response(loop.E, frequencies_hz),
           "D": frequency_response(loop.D, frequencies_hz)}
    if "displacement" in loop.plant.channels:
        try:
            out["N"] = frequency_response(loop.N("displacement"), frequencies_hz)
        except ValueError:  # the plant models no sensor noise
            pass
    return out


MIN_COHERENCE = 0.8  # measured T and S are drawn where the coherence of r and y is at least this


def loop_figure(law: Any, plant: Any, measures: LoopMeasures | None = None, *, title: str | None = None,
                frequencies_hz: np.ndarray | None = None,
                measured: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None) -> Figure:
    """The figure of `law` (a law object of the protocol of `close_loop`, or a ClosedLoopLTI) closed
    around `plant` (any form of `closed_loop.resolve_plant`: preset name, StagePreset, stage file,
    python-control system V → m or plant file, LoopPlant); the measures are computed when not given.
    `measured` = (frequency Hz, T, S, coherence) estimated from a run's data adds |T| and |S|
    (= E) as dots where the coherence is at least MIN_COHERENCE."""
    loop = law if isinstance(law, ClosedLoopLTI) else close_loop(law, plant)
    m = measures if measures is not None else loop_measures(loop, loop.plant)
    f = frequencies_hz if frequencies_hz is not None else default_frequencies_hz(loop.plant.sample_rate_hz)
    responses = loop_responses(loop, f)
    fig = plt.figure(figsize=(12, 9), layout="constrained")
    grid = fig.add_gridspec(3, 2, height_ratios=[1.3, 0.8, 1.1])
    magnitude = fig.add_subplot(grid[0, 0])
    phase = fig.add_subplot(grid[1, 0], sharex=magnitude)
    disturbance = fig.add_subplot(grid[2, 0], sharex=magnitude)
    nyquist = fig.add_subplot(grid[0:2, 1])
    poles = fig.add_subplot(grid[2, 1])

    labels = {"L": "L (loop gain)", "T": f"T: peak {_text(m.peak_t_db, 'dB')}",
              "E": f"E = 1 − T: bandwidth {_text(m.bandwidth_hz, 'Hz', 4)}",
              "N": f"N: ‖N‖₂ {_text(m.h2_noise, '√Hz')}"}
    for i, name in enumerate(("L", "T", "E", "N")):
        if name in responses:
            magnitude.semilogx(f, _db(responses[name]), color=COLORS[i], lw=1, label=labels[name])
    if measured is not None:
        f_m, t_m, s_m, coherence = (np.asarray(a) for a in measured)
        good = (coherence >= MIN_COHERENCE) & (f_m > 0)
        if np.any(good):
            magnitude.semilogx(f_m[good], _db(t_m[good]), ".", ms=3, color=COLORS[1],
                               label=f"measured T (coherence ≥ {MIN_COHERENCE:g})")
            magnitude.semilogx(f_m[good], _db(s_m[good]), ".", ms=3, color=COLORS[2],
                               label=f"measured E (coherence ≥ {MIN_COHERENCE:g})")
    magnitude.axhline(20 * math.log10(MINUS_3_DB), color="0.5", ls=":", lw=0.8)
    if math.isfinite(m.bandwidth_hz):
        magnitude.axvline(m.bandwidth_hz, color=COLORS[2], ls="--", lw=0.8)
    magnitude.set_ylabel("magnitude (dB)")
    magnitude.set_ylim(max(-120.0, float(np.nanmin(_db(responses["T"])[np.isfinite(_db(responses["T"]))])) - 10),
                       max(40.0, float(np.nanmax(_db(responses["L"])[np.isfinite(_db(responses["L"]))])) + 5)
                       if np.isfinite(_db(responses["L"])).any() else 40.0)
    magnitude.legend(loc="lower left", fontsize="small")
    magnitude.set_title("loop maps (3.7)–(3.12)")
    for i, name in enumerate(("L", "T")):
        phase.semilogx(f, np.degrees(np.unwrap(np.angle(responses[name]))), color=COLORS[i], lw=1, label=name)
    phase.set_ylabel("phase (deg)")
    phase.legend(loc="lower left", fontsize="small")
    disturbance.loglog(f, np.abs(responses["D"]) * 1e9, color=COLORS[4], lw=1,
                       label=f"|D|: ‖D‖∞ {_text(m.hinf_disturbance * 1e9, 'nm/V')}")
    if math.isfinite(m.hinf_disturbance):
        disturbance.axhline(m.hinf_disturbance * 1e9, color=COLORS[4], ls="--", lw=0.8)
    disturbance.set_ylabel("d_u → w (nm/V)")
    disturbance.set_xlabel("frequency (Hz)")
    disturbance.legend(loc="lower left", fontsize="small")

    ell = responses["L"]
    nyquist.plot(ell.real, ell.imag, color=COLORS[0], lw=1, label="L(j2πf), 1 Hz … fs/2")
    nyquist.plot(ell.real, -ell.imag, color=COLORS[0], lw=0.6, ls=":")
    circle = np.linspace(0, 2 * math.pi, 361)
    nyquist.plot(np.cos(circle), np.sin(circle), color="0.6", lw=0.6)
    nyquist.plot([-1.0], [0.0], "x", color=COLORS[3], ms=9, mew=2, label="−1")
    reach = 3.0  # the neighbourhood of −1 is what decides the margins
    nyquist.set_xlim(-reach, reach)
    nyquist.set_ylim(-reach, reach)
    nyquist.set_aspect("equal")
    nyquist.set_title(f"Nyquist of L: gain margin {_text(m.gain_margin_db, 'dB')}, "
                      f"phase margin {_text(m.phase_margin_deg, 'deg')}")
    nyquist.legend(loc="upper right", fontsize="small")
    p = np.asarray(m.closed_loop_poles, dtype=complex)
    poles.scatter(p.real, p.imag, marker="x", color=COLORS[3] if not m.stable else COLORS[0])
    poles.axvline(0.0, color="0.4", lw=0.8)
    poles.set_xscale("symlog", linthresh=max(1.0, float(np.min(np.abs(p.real[p.real != 0]))) if
                                                 np.any(p.real != 0) else 1.0))
    poles.set_xlabel("real part (rad/s)")
    poles.set_ylabel("imaginary part (rad/s)")
    poles.set_title(f"closed-loop poles: {'stable' if m.stable else 'UNSTABLE'}, "
                    f"largest real part {_text(m.max_pole_real, 'rad/s', 4)}")
    for ax in (magnitude, phase, disturbance, nyquist, poles):
        ax.grid(True, alpha=0.3, which="both")
    if title:
        fig.suptitle(title)
    return fig
