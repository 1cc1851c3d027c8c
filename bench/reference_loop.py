"""The reference loop of the benches: the loop's mathematics as one tight numba function.

Shared by bench/loop_throughput.py (an LTI law inlined as its matrices) and
bench/scheme_throughput.py (any law through its compiled form, nanopos_plant.compiled): the stage
part — exact ZOH matrices [A_d B_d] and [C D] (normal and amplifier-clamped), DAC/ADC quantisation
with the ENOB noise, sensor and force noise, Coleman-Hodgdon hysteresis (2.23)-(2.24), (2.36),
amplifier clamping — is written once here as two inline helpers, `stage_measure` and
`stage_advance`, and `StageArrays` prepares what they read from a live SimulatedStage (the same
state, matrices and noise draws the loop's stage would use: draw the noise from a stage that is not
run afterwards, or from a second stage built identically). The trajectory and the noise are
precomputed and the buffers allocated once: the practical limit of the loop on this machine.

Covered: a SimulatedStage with any number of Coleman-Hodgdon input non-linearities, no force ADC,
no input/output disturbances, not yet measured at its present sample (a fresh stage). Anything
else raises ValueError naming it.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, types
from numpy.typing import NDArray

from nanopos_plant.compiled import LAW_FUNCTION, CompiledForm, compiled_form, zero_law_step
from nanopos_plant.models.hysteresis import ColemanHodgdon
from nanopos_plant.models.signal_chain import OUT

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# rows of [C D] read at every sample: y = [ADC displacement input, force, q, v_s, u_a, true displacement]
MEASURED_ROWS = ("adc_displacement", "adc_force", "charge", "shunt_voltage", "applied_voltage", "true_displacement")
# rows of scheme_reference's output (the order of nanopos_plant.fast_loop.ROWS / LoopFrame's fields)
OUT_ROWS = ("u_ff", "u", "u_dac", "applied_voltage", "displacement", "true_displacement", "force_voltage",
            "charge", "shunt_voltage")


class StageArrays:
    """What the reference loop needs of a stage for an n-sample run, prepared outside the timing.

    Draws n samples of every noise stream from `stage` (so use a stage that is not run afterwards)."""

    def __init__(self, stage: Any, n: int) -> None:
        view = stage.kernel_view()
        if view.force_adc is not None or view.input_disturbance is not None or view.output_disturbance is not None:
            raise ValueError("the reference loop covers a chain without force ADC or disturbances")
        if view.measured is not None or view.clamped:
            raise ValueError("the reference loop starts from a fresh stage (not measured, not clamped)")
        bad = [type(nl).__name__ for nl in view.nonlinearities if type(nl) is not ColemanHodgdon]
        if bad:
            raise ValueError(f"the reference loop covers Coleman-Hodgdon hysteresis only, not {', '.join(bad)}")
        rows = [OUT[name] for name in MEASURED_ROWS]
        self.xu0 = view.xu.copy()
        self.n_states = int(view.n_states)
        self.mats = (np.ascontiguousarray(view.ab.T), np.ascontiguousarray(view.ab_clamped.T),
                     np.ascontiguousarray(view.cd[rows].T), np.ascontiguousarray(view.cd_clamped[rows].T),
                     np.concatenate([view.amp_c, view.amp_d]), np.ascontiguousarray(view.ua_row),
                     np.ascontiguousarray(view.ua_row_clamped))
        # [limit, 1/g_amp, 1/k_s, DAC (Δ, lo, hi, lim), ADC (Δ, lo, hi, lim)]
        self.k = np.array([view.limit_v, view.inv_amp_gain, view.inv_sensor_gain,
                           *view.dac.kernel_constants(), *view.adc.kernel_constants()])
        self.noise = (view.dac.draw_noise(n).copy(), view.adc.draw_noise(n).copy(),
                      view.sensor_noise.draw(n).copy(), view.force_noise.draw(n).copy())
        # one row [b/a, a, c, K, u, η_h] per Coleman-Hodgdon model (constants, then state)
        ch = [list(nl.kernel_constants()) + list(nl.kernel_state()) for nl in view.nonlinearities]
        self.ch0 = np.array(ch, dtype=float).reshape(len(ch), 6)
        self.n = int(n)


@njit(cache=True, inline="always")
def stage_measure(xu: FloatArray, mt: FloatArray, k: FloatArray, n_adc_i: float, y: FloatArray) -> float:
    """y = the MEASURED_ROWS of [C D] [x; v] (mt: those rows transposed); returns the displacement
    the ADC reads, m (clipped to its codes, rounded to Δ, plus its noise, over the sensor gain)."""
    nv = xu.shape[0]
    for j in range(6):
        y[j] = 0.0
    for q in range(nv):
        xq = xu[q]
        for j in range(6):
            y[j] += mt[q, j] * xq
    v = min(max(y[0], k[8]), k[9])
    return (math.floor(v / k[7] + 0.5) * k[7] + n_adc_i) * k[2]


@njit(cache=True, inline="always")
def stage_advance(xu: FloatArray, u_dac: float, n_dac_i: float, n_w_i: float, n_f_i: float, ns: int,
                  ab_t: FloatArray, ab_ct: FloatArray, amp_row: FloatArray, ua_row: FloatArray,
                  ua_row_c: FloatArray, k: FloatArray, ch: FloatArray, clamped: bool,
                  xnext: FloatArray) -> bool:
    """One ZOH step of the stage from the command u_dac (V before the amplifier): DAC, hysteresis
    d_u (2.23)-(2.24), (2.36), noise inputs, amplifier clamp. Returns whether the amplifier clamps."""
    nv = xu.shape[0]
    v = min(max(u_dac * k[1], k[4]), k[5])
    xu[ns] = math.floor(v / k[3] + 0.5) * k[3] + n_dac_i
    d_u = 0.0
    if ch.shape[0] > 0:
        row = ua_row_c if clamped else ua_row
        u_a = 0.0
        for q in range(nv):
            u_a += row[q] * xu[q]
        for c in range(ch.shape[0]):
            bound = ch[c, 0]
            delta = u_a - ch[c, 4]
            if delta > 0.0:
                ch[c, 5] = -bound + (ch[c, 5] + bound) * math.exp(-ch[c, 1] * delta)  # (2.23)
            elif delta < 0.0:
                ch[c, 5] = bound + (ch[c, 5] - bound) * math.exp(ch[c, 1] * delta)  # (2.24)
            ch[c, 4] = u_a
            d_u += (ch[c, 2] / ch[c, 3] - 1.0) * u_a + ch[c, 5] / ch[c, 3]  # (2.36)
    xu[ns + 1] = d_u
    xu[ns + 2] = n_w_i
    xu[ns + 3] = n_f_i
    for p in range(ns):
        xnext[p] = 0.0
    for q in range(nv):
        xq = xu[q]
        for p in range(ns):
            xnext[p] += ab_t[q, p] * xq
    a_x = 0.0
    a_xn = 0.0
    for q in range(ns):
        a_x += amp_row[q] * xu[q]
        a_xn += amp_row[q] * xnext[q]
    a_v = 0.0
    for q in range(ns, nv):
        a_v += amp_row[q] * xu[q]
    limit = k[0]
    now_clamped = abs(a_xn + a_v) > limit or abs(a_x + a_v) > limit
    if now_clamped:
        xu[ns + 5] = limit if a_xn + a_v > 0 else -limit
        for p in range(ns):
            xnext[p] = 0.0
        for q in range(nv):
            xq = xu[q]
            for p in range(ns):
                xnext[p] += ab_ct[q, p] * xq
    for p in range(ns):
        xu[p] = xnext[p]
    return now_clamped


_V = types.float64[::1]
_M = types.float64[:, ::1]
_IDX = types.int64[::1]
# One explicit signature, the laws as numba's first-class function type (LAW_FUNCTION, as the loop
# kernel calls them): compiled once and loaded from the on-disk cache by later processes. (Passed as
# plain dispatchers, each law's step would type the function anew and miss the cache every run.)
_SCHEME_REFERENCE = types.int64(_M, _V, _M, _M, _M, _M, _V, _V, _V, _V, _V, _V, _V, _V, _M,
                                LAW_FUNCTION, _V, _IDX, LAW_FUNCTION, _V, _IDX, types.boolean, _V, _M)


@njit(_SCHEME_REFERENCE, cache=True)
def scheme_reference(  # the loop of ClosedLoop's sample cycle, one feed-forward and one feedback law
    ref: FloatArray, xu: FloatArray, ab_t: FloatArray, ab_ct: FloatArray, meas_t: FloatArray,
    meas_ct: FloatArray, amp_row: FloatArray, ua_row: FloatArray, ua_row_c: FloatArray, k: FloatArray,
    n_dac: FloatArray, n_adc: FloatArray, n_w: FloatArray, n_f: FloatArray, ch: FloatArray,
    ff_step: Any, ff_data: FloatArray, ff_index: IntArray, fb_step: Any, fb_data: FloatArray,
    fb_index: IntArray, delay: bool, xnext: FloatArray, out: FloatArray,
) -> int:
    """ref = [r, rdot, rddot] rows; the laws are compiled forms (LAW_SIGNATURE steps on w =
    LAW_INPUTS), u_ff = ff, u = u_ff + fb; delay: computational delay of one sample. Writes OUT_ROWS
    into out; returns the number of amplifier saturations."""
    ns = xnext.shape[0]
    w = np.empty(9)
    y = np.empty(6)
    clamped = False
    sats = 0
    u_prev = 0.0
    for i in range(ref.shape[1]):
        disp = stage_measure(xu, meas_ct if clamped else meas_t, k, n_adc[i], y)
        w[0] = ref[0, i]
        w[1] = ref[1, i]
        w[2] = ref[2, i]
        w[3] = disp
        w[4] = y[1]  # no force ADC: the force voltage as it is
        w[5] = y[2]
        w[6] = y[3]
        w[7] = y[4]
        w[8] = y[5]
        u_ff = ff_step(ff_data, ff_index, w)
        u = u_ff + fb_step(fb_data, fb_index, w)
        if delay:
            u_dac = u_prev
            u_prev = u
        else:
            u_dac = u
        clamped = stage_advance(xu, u_dac, n_dac[i], n_w[i], n_f[i], ns, ab_t, ab_ct, amp_row, ua_row,
                                ua_row_c, k, ch, clamped, xnext)
        sats += 1 if clamped else 0
        out[0, i] = u_ff
        out[1, i] = u
        out[2, i] = u_dac
        out[3, i] = y[4]
        out[4, i] = disp
        out[5, i] = y[5]
        out[6, i] = y[1]
        out[7, i] = y[2]
        out[8, i] = y[3]
    return sats


def _zero_form() -> CompiledForm:
    return CompiledForm(zero_law_step, np.zeros(1), np.zeros(1, dtype=np.int64))


def law_forms(feedforward: list[Any], feedback: list[Any], n: int,
              notes: list[str] | None = None) -> tuple[CompiledForm, CompiledForm] | str:
    """The compiled forms of at most one feed-forward and one feedback law (an empty slot: u = 0),
    or the reason the reference loop cannot run them. A node's port without a compiled form of
    its own (it records what its law computes) is looked through to its `law`: u is the law's; what
    was looked through is appended to `notes`."""
    if len(feedforward) > 1 or len(feedback) > 1:
        return "the reference loop takes one feed-forward and one feedback law"
    forms = []
    for laws in (feedforward, feedback):
        if not laws:
            forms.append(_zero_form())
            continue
        law = laws[0]
        inner = getattr(law, "law", None)
        if not callable(getattr(law, "compiled_form", None)) and callable(getattr(inner, "compiled_form", None)):
            if notes is not None:
                notes.append(f"{type(law).__name__} looked through to its law {type(inner).__name__}")
            law = inner
        if not callable(getattr(law, "compiled_form", None)):
            return f"{type(law).__name__} has no compiled_form() on this branch"
        form = compiled_form(law, n)
        if form is None:
            return f"{type(law).__name__}.compiled_form() gives none in its present state"
        forms.append(form)
    return forms[0], forms[1]


class SchemeReference:
    """The reference loop of one scheme: a stage's arrays, the trajectory and the laws' compiled
    forms, all taken before the timing; `run()` starts from that state every time."""

    def __init__(self, stage: Any, trajectory: Any, feedforward: list[Any], feedback: list[Any],
                 computational_delay: int, n: int) -> None:
        self.notes: list[str] = []
        forms = law_forms(feedforward, feedback, n, self.notes)
        if isinstance(forms, str):
            raise ValueError(forms)
        self.stage = StageArrays(stage, n)
        self.ref = np.ascontiguousarray(np.vstack(trajectory.frame(stage.k, n)))
        self.forms = forms
        self.law0 = [(f.data.copy(), f.index.copy()) for f in forms]
        self.delay = computational_delay == 1
        self.n = int(n)

    def run(self) -> tuple[FloatArray, int]:
        """(out rows OUT_ROWS, amplifier saturations)."""
        s = self.stage
        (ffd, ffi), (fbd, fbi) = [(d.copy(), i.copy()) for d, i in self.law0]
        out = np.empty((len(OUT_ROWS), self.n))
        sats = scheme_reference(self.ref, s.xu0.copy(), *s.mats, s.k, *s.noise, s.ch0.copy(),
                                self.forms[0].step, ffd, ffi, self.forms[1].step, fbd, fbi, self.delay,
                                np.empty(s.n_states), out)
        return out, int(sats)


if __name__ == "__main__":  # `make bench` runs every bench/*.py
    print("bench/reference_loop.py is the benches' shared reference loop: nothing to measure on its own "
          "(see loop_throughput.py and scheme_throughput.py)")
