"""ns per `step` of each exported C law (issue 25 item 4: every export — the LTI laws, PI², RC, the
hysteresis compensation and the MRAC), beside the per-sample budget at the thesis rate (10 µs at
100 kHz) and the Python kernel's `law.step` on the same machine; and, where the module has them, ns per
`set_params` (an LTI law's rebuilds and discretises its law in C; RC: `set_period`) and per
`update_controller` (the MRAC's θ_p → θ̄_c map, which also runs inside every N-th step: that step
costs step + update).

Each law (the default tuning of `nanopos_control.export.default_values`, on its chapter's stage) is
exported in double and float, compiled with `cc -std=c99 -O2` as a separate object (the call is not
inlined into the timing loop, as in a real ISR calling the module), and stepped 2,000,000 times on a
cycled table of 4096 pseudo-random (r, y) of micrometre size; the timing driver (here only) uses
POSIX clock_gettime. Best of 5 repeats (the machine is shared). ~30 s in all.
"""
from __future__ import annotations

import pathlib
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Any

for _pkg in sorted((pathlib.Path(__file__).resolve().parents[1] / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

from nanopos_control.export import EXPORT_SCHEMES, build_law, default_values, describe_state, export_c  # noqa: E402
from nanopos_plant.models.samples import ReferenceSample, StageSample  # noqa: E402

BUDGET_NS = 1e9 / 100e3  # one sample period at the thesis' 100 kHz: 10 µs
STEPS = 2_000_000
REPEATS = 5
PYTHON_STEPS = 20_000

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "@NAME@.h"

#define TABLE 4096
static double v[TABLE][@NIN@];

int main(void)
{
    static @NAME@_state s; /* static: RC's delay line, the MRAC's filters */
    unsigned long seed = 12345u;
    volatile double sink = 0.0;
    double best = 1e300;
    int i, j, rep;
    for (i = 0; i < TABLE; ++i) {
        for (j = 0; j < @NIN@; ++j) {  /* LCG in [-1e-6, 1e-6]: micrometre-size r and y */
            seed = (seed * 1103515245u + 12345u) & 0x7fffffffu;
            v[i][j] = ((double)seed / 2147483647.0 - 0.5) * 2e-6;
        }
    }
    for (rep = 0; rep < @REPEATS@; ++rep) {
        struct timespec t0, t1;
        long k;
        double acc = 0.0;
        @NAME@_init(&s);
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (k = 0; k < @STEPS@L; ++k) {
            const double *row = v[k & (TABLE - 1)];
            acc += (double)@NAME@_step(&s, @ARGS@);
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        sink = acc;
        {
            double ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / @STEPS@.0;
            if (ns < best) best = ns;
        }
    }
    (void)sink;
    printf("%.3f\n", best);
#ifdef HAS_SET_PARAMS
    {   /* the same parameters again: the whole check-and-rebuild path */
        @NAME@_params q = s.p;
        struct timespec t0, t1;
        long k;
        const long n = 20000L;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (k = 0; k < n; ++k) {
            if (@NAME@_set_params(&s, &q)) return 1;
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.3f\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n);
    }
#endif
#ifdef HAS_SET_PERIOD
    {   /* RC: the same period again (the taps recomputed) */
        struct timespec t0, t1;
        long k;
        const long n = 20000L;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (k = 0; k < n; ++k) {
            if (@NAME@_set_period(&s, s.period_s, s.delay_advance_s)) return 1;
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.3f\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n);
    }
#endif
#ifdef HAS_UPDATE_CONTROLLER
    {   /* the frame-boundary map (the MRAC's update_law) */
        struct timespec t0, t1;
        long k;
        const long n = 20000L;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (k = 0; k < n; ++k) {
            (void)@NAME@_update_controller(&s, 0);
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.3f\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n);
    }
#endif
    return 0;
}
"""


def c_ns_per_step(files: dict[str, str], n_inputs: int, where: pathlib.Path) -> tuple[float, float | None,
                                                                                     float | None]:
    """(ns per step, ns per set_params or None, ns per update_controller or None)."""
    cc = shutil.which("cc")
    if cc is None:
        raise SystemExit("export_speed: no C compiler `cc` on this machine")
    where.mkdir(parents=True)
    for name, text in files.items():
        (where / name).write_text(text, encoding="ascii")
    module = next(n for n in files if n.endswith(".c") and n != "main.c")[:-2]
    real = f"({module}_real)"
    driver = (DRIVER.replace("@NAME@", module).replace("@NIN@", str(n_inputs)).replace("@STEPS@", str(STEPS))
              .replace("@REPEATS@", str(REPEATS))
              .replace("@ARGS@", ", ".join(f"{real}row[{j}]" for j in range(n_inputs))))
    (where / "bench.c").write_text(driver, encoding="ascii")
    flags = ["-std=c99", "-Wall", "-Werror", "-O2"]
    header = files[f"{module}.h"]
    has_set = f"{module}_set_params(" in header
    has_update = f"{module}_update_controller(" in header
    has_period = f"{module}_set_period(" in header
    if has_period:  # RC: its live change is the period (its set_inner rediscretises like an LTI set_params)
        has_set = False
    defines = ((["-DHAS_SET_PARAMS"] if has_set else []) + (["-DHAS_SET_PERIOD"] if has_period else [])
               + (["-DHAS_UPDATE_CONTROLLER"] if has_update else []))
    subprocess.run([cc, *flags, "-c", f"{module}.c", "-o", "module.o"], cwd=where, check=True)
    subprocess.run([cc, *flags, *defines, "-o", "bench", "bench.c", "module.o", "-lm"], cwd=where, check=True)
    done = subprocess.run([str(where / "bench")], capture_output=True, text=True, check=True, timeout=300)
    values = [float(v) for v in done.stdout.split()]
    step = values.pop(0)
    set_ns = values.pop(0) if has_set or has_period else None
    update_ns = values.pop(0) if has_update else None
    return step, set_ns, update_ns


def python_ns_per_step(law: Any) -> float:
    channels = tuple(law.measurement_channels)
    ref = ReferenceSample(1e-6)
    meas = StageSample(**{"displacement": 0.5e-6, **{ch: 0.5e-6 for ch in channels}})
    step = law.step
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(PYTHON_STEPS):
            step(ref, meas)
        best = min(best, (time.perf_counter() - t0) / PYTHON_STEPS * 1e9)
    return best


def main() -> None:
    print(f"budget per sample at 100 kHz: {BUDGET_NS:.0f} ns; C: best of {REPEATS} x {STEPS:,} steps")
    print(f"{'scheme':12} {'C double':>10} {'C float':>10} {'Python':>10} {'double/budget':>14} "
          f"{'set_params':>11} {'update':>10}  state")
    verdicts = []
    with tempfile.TemporaryDirectory() as tmp:
        for scheme in EXPORT_SCHEMES:
            law, info = build_law(scheme, default_values(scheme))
            n_inputs = 1 + len(law.measurement_channels)
            order = describe_state(law)
            runs = {p: c_ns_per_step(export_c(law, info, p), n_inputs, pathlib.Path(tmp) / f"{scheme}_{p}")
                    for p in ("double", "float")}
            ns = {p: run[0] for p, run in runs.items()}
            _, set_ns, update_ns = runs["double"]
            py = python_ns_per_step(law)
            extra = (f"{set_ns:9.1f}ns" if set_ns is not None else f"{'-':>11}") + " " + \
                (f"{update_ns:8.0f}ns" if update_ns is not None else f"{'-':>10}")
            print(f"{scheme:12} {ns['double']:8.2f}ns {ns['float']:8.2f}ns {py:8.0f}ns "
                  f"{ns['double'] / BUDGET_NS:13.2%} {extra}  {order}")
            # the worst sample: a step that also runs the MRAC's map
            verdicts.append((scheme, max(ns.values()) + (update_ns or 0.0)))
    for scheme, worst in verdicts:
        print(f"{'PASS' if worst < BUDGET_NS else 'FAIL'}  {scheme}: {worst:.1f} ns per step (worst sample) "
              f"< {BUDGET_NS:.0f} ns")


if __name__ == "__main__":
    main()
