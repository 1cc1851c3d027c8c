"""C99 code of the hysteresis compensation of chapter 2 (the Coleman–Hodgdon inverse, (2.9), (2.11),
(2.13) with its exact step (2.29)–(2.30), and the integral augmentation (2.37)–(2.41)), written by hand
to mirror `nanopos_control.laws.hysteresis_compensation.HysteresisCompensation.step` with its
estimators off.

What is exported: the compensator with FIXED parameters — K̂ = initial_gain and (a, b, c) of (2.4)
from initial_alpha/beta/gamma — the open-loop observer η̂_h (2.13) advanced by the exact solution
(2.29)–(2.30) over each increment Δv = K̂ Δu', u_h = (v − η̂_h)/c (2.11), and u_c = k_i ∫(r − w)
(2.37) by the kernel's forward-Euler sum. Live (`set_params`): `compensate` and `integral_gain`, the
two node parameters that act on this fixed-parameter law, validated as the node does (the
descriptor's range [0, 1e15] and `validated()`'s rule).

What is NOT exported: the online identification of §2.5 (the RLS of θ = [α, β, γ] (2.14)–(2.17) with
its filters W_p and the high-pass, the RLS of K (2.9), the covariance bound (D.1), the parameter
smoothing lag). An export of a file with `adapt_hysteresis` or `adapt_gain` true runs the initial
estimates fixed, and says so (a note on the command line, the header). To move the compensator to new
estimates, export again with the estimates the node publishes as the initial ones.

Lambert W: the kernel calls scipy's `lambertw` (principal branch); the C has its own (a branch-point
series or the Taylor start, then Halley's iteration to convergence in the working precision). Both
converge to W(z) within an ulp or two; the observer's state then carries that difference, so double
agrees with the Python kernel to rounding, not bit for bit (the tests' bound: 1e-12 of max |u|).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from nanopos_control.export.lti_c import PRECISIONS, ascii_text, c_identifier, example_main
from nanopos_control.export.schemes import ExportInfo

INTEGRAL_GAIN_MAX = 1e15  # the hysteresis_compensator node's descriptor range of integral_gain, V/(m s)


def _literal(value: float, precision: str) -> str:
    if not math.isfinite(value):
        raise ValueError(f"a parameter is {value}: the law cannot be exported")
    if precision == "double":
        return repr(float(value))
    return f"{float(np.float32(value)):.9e}f"


def export_hysteresis_c(law: Any, info: ExportInfo, precision: str = "double",
                        name: str | None = None) -> dict[str, str]:
    """{file name: text} of `<name>.h`, `<name>.c` and `main.c` for a HysteresisCompensation law
    with its estimators off (ValueError otherwise: the online RLS is not exported)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    p = law.params
    if p.adapt_hysteresis or p.adapt_gain:
        raise ValueError("the online estimators (adapt_hysteresis, adapt_gain) are not exported: build the law "
                         "with both off (build_law does, and says so)")
    name = c_identifier(name or f"nanopos_{info.scheme}")
    macro = name.upper()
    real = f"{name}_real"
    fs = float(law.sample_rate_hz)
    est = law.estimates()
    gain, a, b, c = est["gain"], est["a"], est["b"], est["c"]  # K̂ (2.9), (a, b, c) of (2.4), as the kernel has them
    dt = 1.0 / fs  # the kernel's _dt
    lit = lambda v: _literal(v, precision)  # noqa: E731
    channel = p.measurement_channel
    lines = [
        f"{name} - {info.title} (thesis {info.thesis_section}), scheme '{info.scheme}', exported by nanopos.",
        "",
        "Feed-forward u' = r/K + u_c (2.9), (2.39) with u_c = k_i sum (r - w) T (2.37), then, with compensate",
        "on, the Coleman-Hodgdon inverse u_h = (v - eta_h)/c, v = K u' (2.11): the observer eta_h of (2.13)",
        "advanced over each increment dv by its exact solution (2.29)-(2.30) (Lambert W, principal branch).",
        f"Sample rate fs = {fs!r} Hz (T = {dt!r} s), fixed: call {name}_step once per sample.",
        "Discretisation: none for the observer ((2.13) is rate-independent: exact per increment); the",
        "integral action is the kernel's forward-Euler sum u_c += k_i (r - w) T.",
        f"Inputs r (m) and w = {channel} (m, used by the integral action only); output u_h (V, amplifier-output",
        "scale). State: eta_h (m), v_prev (m), u_c (V).",
        f"Precision: {precision}" + (" (agrees with the Python kernel to rounding; Lambert W by Halley's "
                                      "iteration)." if precision == "double"
                                      else " (parameters rounded to float; see docs/export.md)."),
        f"Tuned on stage preset {info.preset}. FIXED (baked in) compensator parameters, SI:",
        f"  K = {gain!r} m/V (initial_gain), a = {a!r} 1/V, b = {b!r}, c = {c!r} (2.4) from",
        f"  initial_alpha = {p.initial_alpha!r}, initial_beta = {p.initial_beta!r},",
        f"  initial_gamma = {p.initial_gamma!r}",
        f"Live-tunable through {name}_set_params (validated as the node does; a refusal keeps the old values):",
        f"  compensate = {int(p.compensate)}, integral_gain = {p.integral_gain!r} V/(m s)",
        "NOT exported: the online identification of sec. 2.5 (RLS of alpha, beta, gamma (2.14)-(2.17) and of K,",
        "the filters W_p, the covariance bound (D.1), parameter_smoothing_s): the estimates stay at the values",
        "above. Export again with the node's published estimates as initial_* to move the compensator.",
    ]
    lines += [f"  note: {note}" for note in info.notes]
    lines += [
        "The output is not clamped here: clamp it to the amplifier's range in the caller.",
        "No dynamic memory; math.h only (exp, sqrt, fabs, isfinite).",
    ]
    if info.command:
        lines.append(f"Made by: {info.command}")
    comment = "/*\n" + "\n".join((" * " + ascii_text(line)).rstrip() for line in lines) + "\n */\n"
    header = comment + f"""#ifndef {macro}_H
#define {macro}_H

typedef {precision} {real};

#define {macro}_SAMPLE_RATE_HZ {fs!r}

/* The live-tunable parameters (the hysteresis_compensator node's names). */
typedef struct {{
    int compensate;        /* 1: apply (2.11); 0: linear feed-forward (2.9) (+ integral action) only */
    {real} integral_gain;  /* k_i of (2.37), V/(m s), >= 0; 0 = pure feed-forward */
}} {name}_params;

typedef struct {{
    {name}_params p;
    {real} eta_h;   /* observer (2.13), m; |eta_h| <= b/a */
    {real} v_prev;  /* v = K u' of the previous sample, m */
    {real} u_c;     /* integral action (2.37), V */
}} {name}_state;

/* The parameters this module was exported with. */
extern const {name}_params {name}_exported_params;

/* Load {name}_exported_params and put the law at rest (eta_h = 0, u_c = 0: u(0) = 0, sec. 2.3.2). */
void {name}_init({name}_state *s);
/* Back to rest, parameters kept. */
void {name}_reset({name}_state *s);
/* NULL if p is valid, else the reason (the node's range and HysteresisCompensationParams.validated()). */
const char *{name}_check_params(const {name}_params *p);
/* Apply p now (between two steps): NULL on success; else the reason, and the old parameters stay.
 * The observer state and u_c carry over, as HysteresisCompensation.set_params keeps them. */
const char *{name}_set_params({name}_state *s, const {name}_params *p);
/* One sample: u_h from r_k and the measured w_k (m). */
{real} {name}_step({name}_state *s, {real} r, {real} w);

#endif /* {macro}_H */
"""
    fsuf = "" if precision == "double" else "f"
    exp_, sqrt_, fabs_ = (f"exp{fsuf}", f"sqrt{fsuf}", f"fabs{fsuf}")
    eps = "2.220446049250313e-16" if precision == "double" else "1.1920929e-07f"
    source = f"""/* {name}.c - see {name}.h. Generated: mirrors HysteresisCompensation.step
 * (laws/hysteresis_compensation.py), estimators off. */
#include <math.h>
#include "{name}.h"

#define ZERO (({real})0.0)
#define ONE (({real})1.0)
#define TINY (({real}){'1e-300' if precision == 'double' else '1e-37f'}) /* the kernel's max(x, 1e-300): x > 0 */
#define INV_E (({real}){lit(1.0 / math.e)})
#define EULER (({real}){lit(math.e)})
#define EPS (({real}){eps})

static const {real} K_ = {lit(gain)};   /* K of (2.9), m/V */
static const {real} A_ = {lit(a)};      /* a of (2.4), 1/V */
static const {real} B_ = {lit(b)};      /* b of (2.4) */
static const {real} C_ = {lit(c)};      /* c of (2.4) */
static const {real} DT_ = {lit(dt)};    /* T = 1/fs, s */

const {name}_params {name}_exported_params = {{
    {int(p.compensate)}, /* compensate */
    {lit(p.integral_gain)} /* integral_gain */
}};

/* W_0(z) for z in [-1/e, 0]: the principal branch the observer needs (2.29)-(2.30). Start from the
 * branch-point series near -1/e or from z - z^2 elsewhere, then Halley's iteration (as scipy's lambertw)
 * until the step is below a few ulps. */
static {real} lambert_w0_({real} z)
{{
    {real} w, ew, f, wn;
    int i;
    if (z <= -INV_E) {{
        return -ONE;
    }}
    if (z == ZERO) {{
        return ZERO;
    }}
    if (z < (({real})-0.25)) {{
        const {real} p = {sqrt_}((({real})2.0) * (EULER * z + ONE));
        w = -ONE + p * (ONE + p * ((({real})-1.0) / (({real})3.0) + p * ((({real})11.0) / (({real})72.0))));
    }} else {{
        w = z * (ONE - z);
    }}
    for (i = 0; i < 64; ++i) {{
        if (w + ONE == ZERO) {{
            break; /* at the branch point: W = -1 */
        }}
        ew = {exp_}(w);
        f = w * ew - z;
        wn = w - f / (ew * (w + ONE) - (w + (({real})2.0)) * f / ((({real})2.0) * w + (({real})2.0)));
        if ({fabs_}(wn - w) <= (({real})4.0) * EPS * {fabs_}(wn)) {{
            return wn;
        }}
        w = wn;
    }}
    return w;
}}

/* _observer: the exact step of (2.13) over an increment dv = K du, (2.29)-(2.30) */
static void observer_({name}_state *s, {real} dv)
{{
    {real} x0, y0, arg, x, y;
    if (dv == ZERO) {{
        return;
    }}
    if (dv > ZERO) {{
        x0 = A_ * s->eta_h + B_;
        if (!(x0 > TINY)) x0 = TINY;                                   /* x = a eta_h + b > 0 */
        arg = -(x0 / C_) * {exp_}(-(x0 + A_ * dv) / C_);
        if (arg < -INV_E) arg = -INV_E;
        x = -C_ * lambert_w0_(arg);                                    /* (2.29) */
        s->eta_h = (x - B_) / A_;
    }} else {{
        y0 = B_ - A_ * s->eta_h;
        if (!(y0 > TINY)) y0 = TINY;                                   /* y = b - a eta_h > 0 */
        arg = -(y0 / C_) * {exp_}(-(y0 - A_ * dv) / C_);
        if (arg < -INV_E) arg = -INV_E;
        y = -C_ * lambert_w0_(arg);                                    /* (2.30) */
        s->eta_h = (B_ - y) / A_;
    }}
}}

const char *{name}_check_params(const {name}_params *p)
{{
    if (p->compensate != 0 && p->compensate != 1) {{
        return "compensate must be true (1) or false (0)";
    }}
    if (!isfinite(p->integral_gain)) {{
        return "integral_gain must be finite";
    }}
    if (p->integral_gain < ZERO) {{
        return "integral_gain must be >= 0 (2.37)";
    }}
    if (p->integral_gain > (({real}){lit(INTEGRAL_GAIN_MAX)})) {{
        return "integral_gain is above its maximum 1e+15 V/(m s)";
    }}
    return 0;
}}

void {name}_reset({name}_state *s)
{{
    s->eta_h = ZERO; /* at rest, u(0) = 0, eta(0) = 0 (sec. 2.3.2) */
    s->v_prev = ZERO;
    s->u_c = ZERO;
}}

void {name}_init({name}_state *s)
{{
    s->p = {name}_exported_params;
    {name}_reset(s);
}}

const char *{name}_set_params({name}_state *s, const {name}_params *p)
{{
    const char *reason = {name}_check_params(p);
    if (reason) {{
        return reason;
    }}
    s->p = *p; /* eta_h, v_prev and u_c carry over (HysteresisCompensation.set_params) */
    return 0;
}}

{real} {name}_step({name}_state *s, {real} r, {real} w)
{{
    const {real} e = r - w;                              /* (2.38) */
    const {real} udot_c = s->p.integral_gain * e;        /* (2.41) */
    {real} u_lin, v;
    s->u_c += udot_c * DT_;                              /* (2.37) */
    u_lin = r / K_ + s->u_c;                             /* (2.9), (2.39) */
    v = K_ * u_lin;                                      /* K u' of (2.11) */
    if (s->p.compensate) {{
        observer_(s, v - s->v_prev);
        s->v_prev = v;
        return (v - s->eta_h) / C_;                      /* (2.11) */
    }}
    s->v_prev = v;
    return u_lin;
}}
"""
    main = example_main(name, real, precision, ["r", "w"],
                        f"A real-time loop calls {name}_step from its sample ISR or RT thread instead, and "
                        f"{name}_set_params between two samples for a live change (docs/export.md).", libm=True)
    return {f"{name}.h": header, f"{name}.c": source, "main.c": main}
