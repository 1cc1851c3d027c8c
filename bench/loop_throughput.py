"""Closed-loop samples per second at 100 kHz, measured side by side in one run (issue #10).

The loop: the Table 3.1 stage (three modes, DS1103 DAC/ADC with 15 effective bits, capacitive
sensor noise 7.9 pm/sqrt(Hz), both second-order Butterworth filters set by the law), with
Coleman-Hodgdon hysteresis (Table 2.1, 5 um @ 5 Hz row: alpha kept, beta and gamma scaled to the
stage's linear gain K so that d_u of (2.36) is in proportion), tracking a 1 um, 50 Hz modified
triangle (2.11), under
  DI  (Table 3.6: k_i = 6.68e4 V/(um s) = 6.68e10 V/(m s), f_c = 2150 Hz) and
  MRC (Table 3.7: f_c = 3000 Hz, f_m = 2000 Hz, f_l = 2250 Hz, on the truncated model (3.49)).

Measured, for each law:
  ClosedLoop.run, fused compiled frame   (frame_size 100 = the nodes' default, and 1000)
  ClosedLoop.run, Python per-sample path (compiled=False)
  reference: the same mathematics as one tight numba loop (scalar code, buffers allocated once,
             the trajectory and the noise precomputed) over the whole run: the practical limit
  python-control: control.forced_response of the discretised linear closed loop (no
             quantisation, noise, hysteresis or clamping), same length
Targets: fused ClosedLoop.run >= 100 000 samples/s, and >= 25 % of the reference loop. Also shown:
run_frame() called frame by frame (a LoopFrame per frame, as the nodes do), for information.
Every timing is the best of a few repeats (the machine is shared). The reference loop's output is
checked against ClosedLoop's to show it computes the same numbers.
"""
from __future__ import annotations

import math
import os
import pathlib
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from typing import Any

for _pkg in sorted((pathlib.Path(__file__).resolve().parents[1] / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # bench/reference_loop.py

import control  # noqa: E402
import numpy as np  # noqa: E402
from numba import njit  # noqa: E402
from reference_loop import StageArrays, stage_advance, stage_measure  # noqa: E402

from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams  # noqa: E402
from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams  # noqa: E402
from nanopos_plant.loop import ClosedLoop, LoopFrame  # noqa: E402
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params  # noqa: E402
from nanopos_plant.models.signal_chain import IN_DAC, OUT  # noqa: E402
from nanopos_plant.models.stage import SimulatedStage  # noqa: E402
from nanopos_plant.models.trajectories import ModifiedTriangle  # noqa: E402

UM = 1e-6
FS = 100e3
N_FUSED = 200_000  # 2 s simulated
N_PYTHON = 20_000
REPEATS = 5
TARGET_RATE = 100_000.0
TARGET_FRACTION = 0.25


# ------------------------------------------------------------------------------------------
# the loop under test
# ------------------------------------------------------------------------------------------
def make_law(scheme: str) -> Any:
    """DI (Table 3.6) or MRC (Table 3.7) at 100 kHz."""
    if scheme == "DI":
        return DampingIntegral(DampingIntegralParams(integral_gain=6.68e4 / UM, filter_cutoff_hz=2150.0), FS)
    return ModelReferenceControl(ModelReferenceParams.table_3_7(), FS)


def make_loop(scheme: str, compiled: bool = True, frame_size: int = 100, seed: int = 1) -> ClosedLoop:
    """The full Table 3.1 loop of the module docstring."""
    stage = SimulatedStage("table_3_1", seed=seed)
    k = stage.model.dc_gain()
    p = table_2_1_params("5um_5hz")
    s = k / p.gain  # the Table 2.1 stage's K -> this stage's K, alpha (1/V) unchanged
    stage.set_input_nonlinearities([ColemanHodgdon(replace(p, beta=p.beta * s, gamma=p.gamma * s, linear_gain=k))])
    traj = ModifiedTriangle(1.0 * UM, 50.0, FS)
    return ClosedLoop(stage, traj, feedback=[make_law(scheme)], frame_size=frame_size, compiled=compiled)


def best_rate(run: Callable[[], Any], n: int, repeats: int = REPEATS) -> float:
    """Samples per second of `run()` (n samples), best of `repeats`."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return n / best


# ------------------------------------------------------------------------------------------
# the reference: the same mathematics as one tight loop
# ------------------------------------------------------------------------------------------
@njit(cache=True)
def reference_loop(  # the fused frame's equations, specialised to one LTI law on [r, y_m]
    r: np.ndarray, xu: np.ndarray, ab_t: np.ndarray, ab_ct: np.ndarray, meas_t: np.ndarray,
    meas_ct: np.ndarray, amp_row: np.ndarray, ua_row: np.ndarray, ua_row_c: np.ndarray, k: np.ndarray,
    n_dac: np.ndarray, n_adc: np.ndarray, n_w: np.ndarray, n_f: np.ndarray, ch: np.ndarray,
    la: np.ndarray, lb: np.ndarray, lc: np.ndarray, ld: np.ndarray, lx: np.ndarray,
    xnext: np.ndarray, lxnext: np.ndarray, y: np.ndarray, out: np.ndarray,
) -> int:
    """The stage as bench/reference_loop.py's stage_measure / stage_advance (k, ch: StageArrays),
    the law inlined as its matrices. Returns the number of amplifier saturations."""
    ns = xnext.shape[0]
    nl = lx.shape[0]
    clamped = False
    sats = 0
    for i in range(r.shape[0]):
        disp = stage_measure(xu, meas_ct if clamped else meas_t, k, n_adc[i], y)
        ri = r[i]
        u = ld[0] * ri + ld[1] * disp
        for p in range(nl):
            u += lc[p] * lx[p]
        for p in range(nl):
            acc = lb[p, 0] * ri + lb[p, 1] * disp
            for q in range(nl):
                acc += la[p, q] * lx[q]
            lxnext[p] = acc
        for p in range(nl):
            lx[p] = lxnext[p]
        clamped = stage_advance(xu, u, n_dac[i], n_w[i], n_f[i], ns, ab_t, ab_ct, amp_row, ua_row, ua_row_c,
                                k, ch, clamped, xnext)
        sats += 1 if clamped else 0
        out[0, i] = u
        out[1, i] = disp
        out[2, i] = y[5]
        out[3, i] = y[4]
        out[4, i] = y[1]
        out[5, i] = y[2]
    return sats


class Reference:
    """Everything the reference loop needs for an n-sample run, prepared outside the timing."""

    def __init__(self, scheme: str, n: int) -> None:
        loop = make_loop(scheme)  # a fresh loop: same seed, same matrices, same noise
        law = loop.feedback[0]
        self.stage = StageArrays(loop.stage, n)
        if self.stage.ch0.shape[0] != 1:
            raise ValueError("the loop of this bench has one Coleman-Hodgdon model")
        self.r = loop.trajectory.frame(0, n)[0]
        a, b, c, d = law.discrete_matrices()
        self.law = (np.ascontiguousarray(a), np.ascontiguousarray(b), np.ascontiguousarray(c[0]),
                    np.ascontiguousarray(d[0]))
        self.n = n

    def run(self) -> tuple[np.ndarray, int]:
        """(out rows [u, y_m, w, u_a, v_f, q], amplifier saturations)."""
        s = self.stage
        lx = np.zeros(self.law[0].shape[0])
        out = np.empty((6, self.n))
        sats = reference_loop(self.r, s.xu0.copy(), *s.mats, s.k, *s.noise, s.ch0.copy(), *self.law, lx,
                              np.empty(s.n_states), np.empty(lx.shape[0]), np.empty(6), out)
        return out, sats


# ------------------------------------------------------------------------------------------
# python-control: the linear closed loop
# ------------------------------------------------------------------------------------------
def linear_closed_loop(scheme: str) -> control.StateSpace:
    """r -> y_m of the discretised linear loop: the stage's ZOH matrices from the DAC input to the
    ADC reading (divided by the sensor gain) and the law's discrete matrices, joined by interconnect."""
    loop = make_loop(scheme)
    stage, law = loop.stage, loop.feedback[0]
    dsc = stage.discrete()
    g_amp, k_s = stage.chain.amplifier.gain, stage.chain.sensor.gain
    plant = control.ss(dsc.ad, dsc.bd[:, [IN_DAC]] / g_amp, dsc.c[[OUT["adc_displacement"]]] / k_s,
                       dsc.d[[OUT["adc_displacement"]]][:, [IN_DAC]] / g_amp, 1.0 / FS, inputs=["u"], outputs=["y"])
    a, b, c, d = law.discrete_matrices()
    ctrl = control.ss(a, b, c, d, 1.0 / FS, inputs=["r", "y"], outputs=["u"])
    return control.interconnect([plant, ctrl], inplist=["r"], outlist=["y"])


def main() -> None:
    import numba

    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, numba {numba.__version__}, "
          f"python-control {control.__version__}; {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} (the machine is shared: rates are best of {REPEATS})")
    t0 = time.perf_counter()
    make_loop("DI").run(200)  # first call: numba loads (or compiles, first time ever) the kernel
    Reference("DI", 200).run()
    print(f"warm-up (numba cache load or compile): {time.perf_counter() - t0:.2f} s")
    print()
    header = f"{'law':4} {'implementation':52} {'samples/s':>12} {'x real time':>11} {'of ref.':>8}"
    results: list[tuple[str, str, bool]] = []
    for scheme in ("DI", "MRC"):
        print(header)
        ref = Reference(scheme, N_FUSED)
        ref.run()
        loops = {n_frame: make_loop(scheme, frame_size=n_frame) for n_frame in (100, 1000)}
        by_frame = make_loop(scheme, frame_size=100)
        by_frame.run_frame()

        def frame_by_frame(loop: ClosedLoop = by_frame) -> None:
            for _ in range(N_FUSED // 100):
                loop.run_frame()

        rates: dict[str, float] = {"ref": 0.0, "fused100": 0.0, "fused1000": 0.0, "frames100": 0.0}
        for _ in range(REPEATS):  # interleaved, so a busy moment of the shared machine hits all alike
            rates["ref"] = max(rates["ref"], best_rate(ref.run, N_FUSED, repeats=1))
            for n_frame, loop in loops.items():
                rate = best_rate(partial(loop.run, N_FUSED), N_FUSED, repeats=1)
                rates[f"fused{n_frame}"] = max(rates[f"fused{n_frame}"], rate)
            rates["frames100"] = max(rates["frames100"], best_rate(frame_by_frame, N_FUSED, repeats=1))
        rate_ref = rates["ref"]
        traj = loops[100].trajectory

        def frames(traj: Any = traj) -> None:
            for k in range(0, 100_000, 100):
                traj.frame(k, 100)

        t_traj = 1.0 / best_rate(frames, 1000)
        py = make_loop(scheme, compiled=False)
        rates["python"] = best_rate(partial(py.run, N_PYTHON), N_PYTHON, repeats=1)
        cl = linear_closed_loop(scheme)
        t = np.arange(N_FUSED) / FS
        r = ref.r
        control.forced_response(cl, T=t[:100], U=r[:100])
        def simulate(cl: Any = cl, t: np.ndarray = t, r: np.ndarray = r) -> None:
            control.forced_response(cl, T=t, U=r)

        rates["control"] = best_rate(simulate, N_FUSED, repeats=1)
        # the reference computes the same numbers as ClosedLoop
        rec: LoopFrame = make_loop(scheme).run(N_PYTHON)
        out, _ = ref.run()
        diff = max(float(np.max(np.abs(out[1, :N_PYTHON] - rec.displacement)) / np.max(np.abs(rec.displacement))),
                   float(np.max(np.abs(out[0, :N_PYTHON] - rec.u)) / np.max(np.abs(rec.u))))
        rows = (
            ("ClosedLoop.run, fused compiled frame, frame_size 100", rates["fused100"]),
            ("ClosedLoop.run, fused compiled frame, frame_size 1000", rates["fused1000"]),
            ("run_frame() frame by frame, frame_size 100 (as nodes)", rates["frames100"]),
            ("ClosedLoop.run, Python per-sample path (compiled=False)", rates["python"]),
            ("reference: one tight numba loop (same mathematics)", rate_ref),
            ("python-control forced_response (linear loop only)", rates["control"]),
        )
        for name, rate in rows:
            print(f"{scheme:4} {name:52} {rate:12,.0f} {rate / FS:11.2f} {rate / rate_ref:8.1%}")
        print(f"     reference vs ClosedLoop over {N_PYTHON} samples: max relative difference {diff:.1e}")
        print(f"     trajectory.frame(k0, 100) of the modified triangle alone: {t_traj * 1e6:.0f} us per frame "
              f"({t_traj / 100 * FS:.1%} of real time at frame_size 100)")
        print(f"     fused frame_size 100 vs Python path: x{rates['fused100'] / rates['python']:.1f}; "
              f"vs python-control: x{rates['fused100'] / rates['control']:.1f}")
        for n_frame in (100, 1000):
            rate = rates[f"fused{n_frame}"]
            results.append((f"{scheme} frame_size {n_frame}: >= {TARGET_RATE:,.0f} samples/s "
                            f"({rate:,.0f})", "", rate >= TARGET_RATE))
            results.append((f"{scheme} frame_size {n_frame}: >= {TARGET_FRACTION:.0%} of the reference loop "
                            f"({rate / rate_ref:.1%})", "", rate >= TARGET_FRACTION * rate_ref))
        print()
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    for text, _, ok in results:
        print(f"{'PASS' if ok else 'FAIL'}  {text}")


if __name__ == "__main__":
    main()
