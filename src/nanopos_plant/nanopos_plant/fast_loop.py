"""Fused compiled frame of the loop executor: the whole sample cycle of ARCHITECTURE.md, for a
whole frame, in one numba function.

`ClosedLoop.run_frame` uses it automatically when every element has a compiled form:

- the stage is a SimulatedStage (exact ZOH matrices, DAC/ADC quantisation with their ENOB noise,
  sensor and force noise, amplifier clamping with its clamped matrices) whose input
  non-linearities, if switched on, each give a `compiled_form(n)` (Coleman–Hodgdon (2.23)–(2.24),
  (2.36), Preisach, creep: nanopos_plant.compiled); input/output disturbances are pure functions
  of k and are evaluated for the frame beforehand;
- the trajectory frame comes from `trajectory.frame(k0, n)` as on the Python path;
- every feed-forward and feedback law gives a `compiled_form(n)` (LTI laws, PI², RC, MRAC,
  hysteresis and creep compensation, and ports that forward their law's form).

That method is the whole contract (nanopos_plant.compiled); nothing else about a law is inspected.
A stage wrapper (e.g. a node's guarded stage) is stepped only through its `fused_stage()` hook,
see `fused_stage`; without the hook the wrapper keeps the Python path.

An element without a form now (a hand-written law, a subclass that redefines `step` only, a
non-linearity without one) makes `unsupported_reason` name it and the loop runs the Python
per-sample path. Both paths draw the same noise in the same order (`Converter.draw_noise`,
`NoiseStream.draw`), so a frame equals the Python frame to rounding (the order of a few
floating-point sums differs).

The kernel is compiled with numba's `cache=True`: the first call in a fresh environment compiles
it (a few seconds) and stores it beside this file; later processes load it in well under a second.
The forms' steps are called by address, so one compiled kernel serves every combination.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from nanopos_plant.compiled import (
    CompiledForm,
    compiled_form,
    function_addresses,
    law_function,
    no_compiled_form_reason,
    nonlinearity_function,
    zero_law_step,
    zero_nonlinearity_step,
)
from nanopos_plant.models.samples import StageSample
from nanopos_plant.models.signal_chain import OUT
from nanopos_plant.models.stage import SimulatedStage

if TYPE_CHECKING:
    from nanopos_plant.loop import ClosedLoop, LoopFrame

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# rows of the stage output matrix read at every sample, in the kernel's order
_MEAS_ROWS = [OUT[name] for name in
              ("adc_displacement", "adc_force", "charge", "shunt_voltage", "applied_voltage", "true_displacement")]
_ZERO = np.zeros(1)  # noise of an absent force ADC, data of the empty law slot (never read)
_ZERO_INDEX = np.zeros(1, dtype=np.int64)
MAX_LAWS = 4  # law slots of the compiled frame (feed-forward + feedback); more run on the Python path
MAX_NONLINEARITIES = 3  # input non-linearity slots of the stage (hysteresis, creep, ...)
# rows of the kernel's output array (same order as the Python path's record)
ROWS = ("u_ff", "u", "u_dac", "applied_voltage", "displacement", "true_displacement", "force_voltage",
        "charge", "shunt_voltage")


# ------------------------------------------------------------------------------------------
# the compiled frame
# ------------------------------------------------------------------------------------------
@njit(cache=True)
def _convert(v: float, lsb: float, lo: float, hi: float, limit: float, noise: float) -> tuple[float, int]:
    """Converter.convert: clip to the codes, round to Δ, add the ENOB noise (4.23); (value, saturated)."""
    sat = 0
    if v > hi:
        if v > limit:
            sat = 1
        v = hi
    elif v < lo:
        sat = 1
        v = lo
    return math.floor(v / lsb + 0.5) * lsb + noise, sat


@njit(cache=True)
def _frame_kernel(  # one flat signature of arrays keeps numba's dispatch cheap
    r: FloatArray, rdot: FloatArray, rddot: FloatArray, xu: FloatArray, ab: FloatArray, ab_c: FloatArray,
    meas: FloatArray, meas_c: FloatArray, rows: FloatArray, sc: FloatArray, flags: IntArray, n_dac: FloatArray,
    n_adc: FloatArray, n_fadc: FloatArray, n_w: FloatArray, n_f: FloatArray, ext: FloatArray,
    nl_addr: IntArray, nd0: FloatArray, ni0: IntArray, nd1: FloatArray, ni1: IntArray, nd2: FloatArray,
    ni2: IntArray, dt: float, law_addr: IntArray, d0: FloatArray, i0: IntArray, d1: FloatArray, i1: IntArray,
    d2: FloatArray, i2: IntArray, d3: FloatArray, i3: IntArray, out: FloatArray,
) -> None:
    """Step the stage and the laws over len(r) samples; state arrays are updated in place.

    ab, ab_c (x_{k+1} = [A_d B_d] [x; v]) and meas, meas_c (the six read rows of [C D]) are given
    transposed, so every matrix-vector product runs column by column over contiguous memory;
    rows = [amplifier_unsaturated, applied_voltage, applied_voltage clamped] rows of [C D].
    sc = [amp limit, 1/g_amp, 1/k_s, u_prev, cached y (6), DAC, ADC, force ADC (Δ, lo, hi, limit)];
    flags = [n_states, clamped, force ADC, delay, cached y, number of feed-forward laws, first
    output column, saturations DAC, ADC, force ADC, amplifier (incremented)]; noise: n_dac, n_w,
    n_f per sample, n_adc, n_fadc per conversion (one fewer with a cached y_k0, whose conversion is
    done); ext rows = d_u, d_w; the stage's input non-linearities: the compiled forms in the first
    flags[12] (at most MAX_NONLINEARITIES) slots, addresses nl_addr[j], arrays (ndj, nij), stepped
    with u_a and dt once per sample, their d_u summed (2.34)–(2.36); laws: the
    compiled forms (nanopos_plant.compiled) in the first flags[11] (at most MAX_LAWS) slots: law j's
    step has the addresses law_addr[j] and runs on (dj, ij), once per sample with w = LAW_INPUTS
    (unused slots hold the zero law). Sample i goes to column flags[6] + i of out (rows of ROWS).
    """
    n = r.shape[0]
    ns = flags[0]
    nv = xu.shape[0]
    clamped = flags[1] != 0
    has_fadc = flags[2] != 0
    delay = flags[3] != 0
    n_ff = flags[5]
    col = flags[6]
    limit = sc[0]
    inv_amp = sc[1]
    inv_sen = sc[2]
    u_prev = sc[3]
    n_laws = flags[11]
    n_nl = flags[12]
    g0: Any = nonlinearity_function(nl_addr[0, 0], nl_addr[0, 1])
    g1: Any = nonlinearity_function(nl_addr[1, 0], nl_addr[1, 1])
    g2: Any = nonlinearity_function(nl_addr[2, 0], nl_addr[2, 1])
    f0: Any = law_function(law_addr[0, 0], law_addr[0, 1])  # one indirect call per law and sample
    f1: Any = law_function(law_addr[1, 0], law_addr[1, 1])
    f2: Any = law_function(law_addr[2, 0], law_addr[2, 1])
    f3: Any = law_function(law_addr[3, 0], law_addr[3, 1])
    off = flags[4]  # ADC noise index = i - off
    xnext = np.empty(ns)
    w = np.empty(9)  # LAW_INPUTS: r, rdot, rddot, MEASUREMENT_CHANNELS
    y = np.empty(6)
    for i in range(n):
        # 1. y_k = stage.measure()
        if i == 0 and flags[4] != 0:
            for j in range(6):
                w[j + 3] = sc[4 + j]
        else:
            rows_t = meas_c if clamped else meas
            for j in range(6):
                y[j] = 0.0
            for q in range(nv):  # column-wise, so the six independent sums vectorise
                xq = xu[q]
                for j in range(6):
                    y[j] += rows_t[q, j] * xq
            v, s = _convert(y[0], sc[14], sc[15], sc[16], sc[17], n_adc[i - off])
            flags[8] += s
            w[3] = v * inv_sen  # displacement, m
            if has_fadc:
                v, s = _convert(y[1], sc[18], sc[19], sc[20], sc[21], n_fadc[i - off])
                flags[9] += s
                w[4] = v
            else:
                w[4] = y[1]
            w[5] = y[2]
            w[6] = y[3]
            w[7] = y[4]
            w[8] = y[5]
        # 2. r_k;  3.-4. the laws: u_ff = sum of feed-forward, u = u_ff + sum of feedback
        w[0] = r[i]
        w[1] = rdot[i]
        w[2] = rddot[i]
        u_ff = 0.0
        u = 0.0
        for j in range(n_laws):
            if j == n_ff:
                u = u_ff
            if j == 0:
                v_law = f0(d0, i0, w)
            elif j == 1:
                v_law = f1(d1, i1, w)
            elif j == 2:
                v_law = f2(d2, i2, w)
            else:
                v_law = f3(d3, i3, w)
            if j < n_ff:
                u_ff += v_law
            else:
                u += v_law
        if n_laws == n_ff:
            u = u_ff
        if delay:
            u_dac = u_prev
            u_prev = u
        else:
            u_dac = u
        # 5.-6. stage.advance(u_dac)
        v, s = _convert(u_dac * inv_amp, sc[10], sc[11], sc[12], sc[13], n_dac[i])
        flags[7] += s
        xu[ns] = v
        d_u = 0.0
        if n_nl > 0:
            ua = 2 if clamped else 1
            u_a = 0.0
            for q in range(nv):
                u_a += rows[ua, q] * xu[q]
            d_u += g0(nd0, ni0, u_a, dt)
            if n_nl > 1:
                d_u += g1(nd1, ni1, u_a, dt)
                if n_nl > 2:
                    d_u += g2(nd2, ni2, u_a, dt)
        d_u += ext[0, i]
        xu[ns + 1] = d_u
        xu[ns + 2] = n_w[i]
        xu[ns + 3] = n_f[i]
        xu[ns + 4] = ext[1, i]
        for p in range(ns):
            xnext[p] = 0.0
        for q in range(nv):
            xq = xu[q]
            for p in range(ns):
                xnext[p] += ab[q, p] * xq
        a_x = 0.0
        a_xn = 0.0
        for q in range(ns):
            a_x += rows[0, q] * xu[q]
            a_xn += rows[0, q] * xnext[q]
        a_v = 0.0
        for q in range(ns, nv):
            a_v += rows[0, q] * xu[q]
        amp_start = a_x + a_v
        amp_end = a_xn + a_v
        if abs(amp_end) > limit or abs(amp_start) > limit:
            xu[ns + 5] = limit if amp_end > 0 else -limit
            for p in range(ns):
                xnext[p] = 0.0
            for q in range(nv):
                xq = xu[q]
                for p in range(ns):
                    xnext[p] += ab_c[q, p] * xq
            clamped = True
            flags[10] += 1
        else:
            clamped = False
        for q in range(ns):
            xu[q] = xnext[q]
        k = col + i
        out[0, k] = u_ff
        out[1, k] = u
        out[2, k] = u_dac
        out[3, k] = w[7]
        out[4, k] = w[3]
        out[5, k] = w[8]
        out[6, k] = w[4]
        out[7, k] = w[5]
        out[8, k] = w[6]
    sc[3] = u_prev
    flags[1] = 1 if clamped else 0


# ------------------------------------------------------------------------------------------
# which elements have a compiled form
# ------------------------------------------------------------------------------------------
def law_unsupported_reason(law: Any) -> str | None:
    """Why `law` has no compiled form now (None when `law.compiled_form(n)` gives one): the
    contract of nanopos_plant.compiled, nothing else is inspected."""
    return no_compiled_form_reason(law)


def fused_stage(stage: Any) -> SimulatedStage | None:
    """The SimulatedStage a compiled frame may step for the loop's `stage`: the stage itself, or
    what a wrapper's `fused_stage()` hook returns (a wrapper returns None while its `advance` does
    more than pass the command through, e.g. in a safe state; after a compiled frame its optional
    `fused_frame_done(u_dac_last)` is called). Any other wrapper keeps the Python path."""
    if type(stage) is SimulatedStage:
        return stage
    hook = getattr(stage, "fused_stage", None)
    inner = hook() if callable(hook) else None
    return inner if type(inner) is SimulatedStage else None


def unsupported_reason(loop: ClosedLoop) -> str | None:
    """None if every element of `loop` has a compiled form, else what has none."""
    stage = fused_stage(loop.stage)
    if stage is None:
        return (f"stage {type(loop.stage).__name__} is neither a SimulatedStage nor a wrapper whose "
                "fused_stage() gives one now")
    nonlinearities = stage.kernel_view().nonlinearities
    if len(nonlinearities) > MAX_NONLINEARITIES:
        return f"{len(nonlinearities)} input non-linearities: the compiled frame steps at most {MAX_NONLINEARITIES}"
    for nl in nonlinearities:
        reason = no_compiled_form_reason(nl)
        if reason is not None:
            return f"input non-linearity: {reason}"
    laws = loop.feedforward + loop.feedback
    if len(laws) > MAX_LAWS:
        return f"{len(laws)} laws: the compiled frame steps at most {MAX_LAWS}"
    for law in laws:
        reason = law_unsupported_reason(law)
        if reason is not None:
            return reason
    return None


def _forms(elements: Sequence[Any], n: int, slots: int) -> list[CompiledForm] | None:
    """The compiled forms of `elements` for a frame of n samples, or None if one has none now (or
    there are more than `slots`)."""
    if len(elements) > slots:
        return None
    forms = []
    for law in elements:
        form = compiled_form(law, n)
        if form is None:
            return None
        forms.append(form)
    return forms


# ------------------------------------------------------------------------------------------
# the frame runner
# ------------------------------------------------------------------------------------------
@dataclass
class _StagePlan:
    """Rows of the stage matrices the kernel reads (rebuilt when the stage re-discretises)."""

    key: tuple[Any, ...]
    meas: FloatArray  # transposed
    meas_c: FloatArray
    ab: FloatArray  # transposed
    ab_c: FloatArray
    rows: FloatArray  # amplifier_unsaturated, applied_voltage, applied_voltage clamped
    sc: FloatArray  # the kernel's sc, constants filled in


def _stage_plan_current(plan: _StagePlan | None, view: Any) -> bool:
    if plan is None:
        return False
    key = plan.key
    return (key[0] is view.ab and key[1] is view.ab_clamped and key[2] is view.cd and key[3] is view.cd_clamped
            and key[4] is view.amp_c and key[5] is view.amp_d and key[6] is view.ua_row
            and key[7] is view.ua_row_clamped and key[8] is view.dac and key[9] is view.adc
            and key[10] is view.force_adc and key[11] == len(view.nonlinearities))


def _stage_plan(view: Any) -> _StagePlan:
    key = (view.ab, view.ab_clamped, view.cd, view.cd_clamped, view.amp_c, view.amp_d, view.ua_row,
           view.ua_row_clamped, view.dac, view.adc, view.force_adc, len(view.nonlinearities))
    sc = np.zeros(22)
    sc[10:14] = view.dac.kernel_constants()
    sc[14:18] = view.adc.kernel_constants()
    sc[18:22] = view.force_adc.kernel_constants() if view.force_adc is not None else (1.0, -1.0, 1.0, 1.0)
    rows = np.ascontiguousarray(np.vstack([np.concatenate([view.amp_c, view.amp_d]), view.ua_row,
                                           view.ua_row_clamped]))
    return _StagePlan(
        key, np.ascontiguousarray(view.cd[_MEAS_ROWS].T), np.ascontiguousarray(view.cd_clamped[_MEAS_ROWS].T),
        np.ascontiguousarray(view.ab.T), np.ascontiguousarray(view.ab_clamped.T), rows, sc,
    )


class FusedRunner:
    """Runs frames of one ClosedLoop through the compiled kernel.

    Keeps what does not change from frame to frame: the packed law and stage matrices (re-packed
    only when a law's or the stage's matrices are new arrays, i.e. after a parameter change), the
    kernel's constant and flag buffers, and zero disturbance frames."""

    def __init__(self) -> None:
        self._stage: _StagePlan | None = None
        self._zeros: dict[int, FloatArray] = {}  # d_u = d_w = 0 frames (the kernel only reads them)
        self._flags = np.zeros(13, dtype=np.int64)
        self._law_addr = np.zeros((MAX_LAWS, 2), dtype=np.int64)
        self._nl_addr = np.zeros((MAX_NONLINEARITIES, 2), dtype=np.int64)
        self._slot_cache: dict[str, tuple[tuple[Any, ...], tuple[Any, ...]]] = {}

    def _slots(self, forms: list[CompiledForm], addr: IntArray, empty: Any, role: str) -> tuple[Any, ...]:
        """The kernel's arguments for a group of slots: addresses [slots, 2], then (data, index) per
        slot (the empty ones hold `empty`, which is never called). Kept while the forms hand the same
        step and arrays (a cached LTI form does, frame after frame)."""
        key = (role, *(x for f in forms for x in (f.step, f.data, f.index)))
        cached = self._slot_cache.get(role)
        if cached is not None and len(cached[0]) == len(key) and all(a is b for a, b in zip(cached[0], key,
                                                                                               strict=True)):
            return cached[1]
        slots: list[Any] = [addr]
        for j in range(addr.shape[0]):
            f = forms[j] if j < len(forms) else None
            addr[j] = function_addresses(f.step if f is not None else empty, role)
            slots += [f.data, f.index] if f is not None else [_ZERO, _ZERO_INDEX]
        self._slot_cache[role] = (key, tuple(slots))
        return tuple(slots)

    def run_frame(self, loop: ClosedLoop, n: int) -> LoopFrame | None:
        """One frame of `n` samples (the pending changes have already run), or None — with nothing
        touched — when an element of the loop has no compiled form (`unsupported_reason`)."""
        from nanopos_plant.loop import LoopFrame

        out = np.empty((len(ROWS), n))
        done = self._step(loop, n, out, 0, None)
        if done is None:
            return None
        k0, traj, counts, fs = done
        r_arr, v_arr, a_arr = traj
        return LoopFrame(
            k0=k0, t=np.arange(k0, k0 + n) / fs, r=r_arr, rdot=v_arr, rddot=a_arr,
            u_ff=out[0], u=out[1], u_dac=out[2], applied_voltage=out[3], displacement=out[4],
            true_displacement=out[5], force_voltage=out[6], charge=out[7], shunt_voltage=out[8],
            dac_saturations=counts[0], amplifier_saturations=counts[1], adc_saturations=counts[2],
        )

    def run_into(
        self, loop: ClosedLoop, n: int, record: FloatArray, at: int,
    ) -> tuple[int, tuple[int, int, int]] | None:
        """One frame written into columns at .. at + n - 1 of `record` (rows: r, rdot, rddot, then
        ROWS); (k0, (DAC, amplifier, ADC saturations)), or None as `run_frame`."""
        done = self._step(loop, n, record[3:], at, record)
        if done is None:
            return None
        return done[0], done[2]

    def _step(
        self, loop: ClosedLoop, n: int, out: FloatArray, at: int, record: FloatArray | None,
    ) -> tuple[int, Any, tuple[int, int, int], float] | None:
        stage = fused_stage(loop.stage)
        if stage is None:
            return None
        view = stage.kernel_view()
        nl_forms = _forms(view.nonlinearities, n, MAX_NONLINEARITIES)
        if nl_forms is None:
            return None
        forms = _forms(loop.feedforward + loop.feedback, n, MAX_LAWS)
        if forms is None:
            return None
        sp = self._stage
        if not _stage_plan_current(sp, view):
            sp = self._stage = _stage_plan(view)
        assert sp is not None
        k0 = view.k
        traj = loop.trajectory.frame(k0, n)
        if record is not None:  # the record's r, rdot, rddot rows take the trajectory frame
            record[0, at:at + n] = traj[0]
            record[1, at:at + n] = traj[1]
            record[2, at:at + n] = traj[2]
            r, rdot, rddot = record[0, at:at + n], record[1, at:at + n], record[2, at:at + n]
        else:
            r, rdot, rddot = (t if t.flags.c_contiguous and t.dtype == np.float64 else
                              np.ascontiguousarray(t, dtype=float) for t in traj)
        slots = self._slots(forms, self._law_addr, zero_law_step, "law")
        cached = view.measured
        sc = sp.sc
        sc[0] = view.limit_v
        sc[1] = view.inv_amp_gain
        sc[2] = view.inv_sensor_gain
        sc[3] = loop.delayed_command
        if cached is not None:
            sc[4:10] = (cached.displacement, cached.force_voltage, cached.charge, cached.shunt_voltage,
                        cached.applied_voltage, cached.true_displacement)
        flags = self._flags
        flags[:7] = (view.n_states, view.clamped, view.force_adc is not None, loop.computational_delay,
                     cached is not None, len(loop.feedforward), at)
        flags[7:] = 0
        flags[11] = len(forms)
        flags[12] = len(nl_forms)
        n_meas = n - 1 if cached is not None else n  # a cached y_k0 was converted already
        fadc = view.force_adc
        ext: FloatArray | None
        if view.input_disturbance is not None or view.output_disturbance is not None:
            ext = np.zeros((2, n))
            if view.input_disturbance is not None:
                ext[0] = [view.input_disturbance.value(k) for k in range(k0, k0 + n)]
            if view.output_disturbance is not None:
                ext[1] = [view.output_disturbance.value(k) for k in range(k0, k0 + n)]
        else:
            ext = self._zeros.get(n)
            if ext is None:
                ext = self._zeros[n] = np.zeros((2, n))
        assert ext is not None
        nl_slots = self._slots(nl_forms, self._nl_addr, zero_nonlinearity_step, "nonlinearity")
        _frame_kernel(  # type: ignore[call-arg]  # numba's Dispatcher stub takes no arguments
            r, rdot, rddot, view.xu, sp.ab, sp.ab_c, sp.meas, sp.meas_c, sp.rows, sc, flags,
            view.dac.draw_noise(n), view.adc.draw_noise(n_meas),
            fadc.draw_noise(n_meas) if fadc is not None else _ZERO, view.sensor_noise.draw(n),
            view.force_noise.draw(n), ext, *nl_slots, view.dt, *slots, out,
        )
        # hand the state back
        for form in forms:
            form.finish()
        for form in nl_forms:
            form.finish()
        loop.delayed_command = float(sc[3])
        n_dac, n_adc, n_fadc, n_amp = int(flags[7]), int(flags[8]), int(flags[9]), int(flags[10])
        view.dac.saturations += n_dac
        view.adc.saturations += n_adc
        if fadc is not None:
            fadc.saturations += n_fadc
        e = at + n - 1
        last = StageSample(float(out[4, e]), float(out[6, e]), float(out[7, e]), float(out[8, e]),
                           float(out[3, e]), float(out[5, e]))
        stage.kernel_commit(n, bool(flags[1]), n_amp, last)
        if loop.stage is not stage:
            done = getattr(loop.stage, "fused_frame_done", None)
            if callable(done):
                done(float(out[2, e]))
        return k0, traj, (n_dac, n_amp, n_adc), stage.sample_rate_hz
