"""C99 code of plug-in repetitive control around its inner LTI law (thesis §4.3.1, (4.5)–(4.10)),
mirroring `nanopos_control.laws.repetitive.RepetitiveControl.step` with the numbers of the Python
objects: the inner law's reference-prefilter copy, the shared-pole [Q; R] filter, the fractional-delay
line (Lagrange FIR or Thiran all-pass, `fractional_delay.py`) and the inner law's discrete matrices,
each summed in numpy's order as in `lti_c` (so double agrees to rounding).

Per sample (Fig. 4.5a): ē = (W_a r) − y; z = delay line read; [q, p] = C x + D z, x ← A x + B z;
push ē + q; u = inner.step(r, y − p). Live: the period and τ_δ (`<name>_set_period`, as
`RepetitiveControl.set_period`, the rc_controller node's reference_period_s / delay_advance_s: the
delay line's bulk delay and taps are recomputed in C by the formulas of `fractional_delay.py`, the
history kept) and the inner law's parameters (`<name>_set_inner`: its controller_lti() rebuilt and
discretised in C as `lti_live` does, the W_a copy rebuilt and restarted as `refresh_inner`). Baked in
at export time: Q, W_T, k_T (their change redesigns Butterworth filters: export again), the inner
law's filter order; the buffer holds max_period_s.
The exporter reads the RC block's discretised filters and delay line from its (private) attributes:
they are what the Python step runs, and nowhere else public.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_control.export.lti_c import (
    PRECISIONS,
    ascii_text,
    c_identifier,
    example_main,
    products,
    sum_text,
    void_unused,
)
from nanopos_control.export.lti_live import check_lines, live_spec, tustin_c
from nanopos_control.export.schemes import ExportInfo
from nanopos_control.laws.base import LinearControlLaw


def _lit(value: float, precision: str) -> str:
    if not math.isfinite(value):
        raise ValueError(f"a constant is {value}: the law cannot be exported")
    return repr(float(value)) if precision == "double" else f"{float(np.float32(value)):.9e}f"


def _state_lti_lines(prefix: str, state: str, n: int, inputs: list[str], output: str, real: str) -> list[str]:
    """`output` = C x + D v, then x ← A x + B v, with the matrices s->{prefix}ad, bd, cd, dd (live)."""
    xs = [f"{state.replace('s->', '')}{i}" for i in range(n)]
    lines = [f"    const {real} {x} = {state}[{i}];" for i, x in enumerate(xs)]
    cx = " + ".join(f"s->{prefix}cd[{j}] * {x}" for j, x in enumerate(xs)) or "ZERO"
    dv = " + ".join(f"s->{prefix}dd[{j}] * {v}" for j, v in enumerate(inputs))
    lines.append(f"    const {real} {output} = ({cx}) + ({dv});")
    for i in range(n):
        ax = " + ".join(f"s->{prefix}ad[{i}][{j}] * {x}" for j, x in enumerate(xs))
        bv = " + ".join(f"s->{prefix}bd[{i}][{j}] * {v}" for j, v in enumerate(inputs))
        lines.append(f"    {state}[{i}] = ({ax}) + ({bv});")
    return lines


def _lti_lines(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[np.float64], d: NDArray[np.float64],
               state: str, inputs: list[str], outputs: list[str], real: str, precision: str) -> list[str]:
    """Lines computing `outputs` = C x + D v, then x ← A x + B v, on the array `state` (old x in locals)."""
    n = a.shape[0]
    xs = [f"{state.replace('s->', '').replace('[', '').replace(']', '')}{i}" for i in range(n)]
    lines = [f"    const {real} {x} = {state}[{i}];" for i, x in enumerate(xs)]
    for k, name in enumerate(outputs):
        lines.append(f"    const {real} {name} = ({sum_text(products(c[k], xs, precision))}) + "
                     f"({sum_text(products(d[k], inputs, precision))});")
    for i in range(n):
        lines.append(f"    {state}[{i}] = ({sum_text(products(a[i], xs, precision))}) + "
                     f"({sum_text(products(b[i], inputs, precision))});")
    return lines


def export_rc_c(rc: Any, info: ExportInfo, precision: str = "double", name: str | None = None) -> dict[str, str]:
    """{file name: text} of `<name>.h`, `<name>.c` and `main.c` for a RepetitiveControl whose inner law is
    a LinearControlLaw on one measurement channel (PI of §4.3.2 or DI of §3.4.6)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    inner = rc.inner
    if not isinstance(inner, LinearControlLaw) or tuple(inner.measurement_channels) != ("displacement",):
        raise ValueError(f"the RC export needs an LTI inner law on the displacement, got {type(inner).__name__}")
    name = c_identifier(name or f"nanopos_{info.scheme}")
    macro = name.upper()
    real = f"{name}_real"
    line, qr, pre = rc.discrete_form()
    capacity, order, bulk = int(line.capacity), int(line.order), int(line.bulk)
    taps = np.asarray(line.taps, dtype=float)
    thiran = line.method == "thiran"
    ai, bi, ci, di = (np.asarray(m, dtype=float) for m in inner.discrete_matrices())
    aq, bq, cq, dq = (np.asarray(m, dtype=float) for m in qr)
    n_pre = 0 if pre is None else int(np.asarray(pre[0]).shape[0])
    n_qr, n_in = aq.shape[0], ai.shape[0]
    p = rc.params
    fs = float(rc.sample_rate_hz)
    ispec = live_spec(str(info.params.get("inner", "pi")), inner)
    if ispec is None:
        raise ValueError(f"the RC export has no live form of its inner law {type(inner).__name__}")
    inner_fields = [f.name for f in ispec.fields]
    inner_members = "\n".join([f"    {real} {f};" for f in inner_fields]
                              + [f"    {real if t == 'real' else t} {f};" for f, t in ispec.fixed])
    lines = [
        f"{name} - {info.title} (thesis {info.thesis_section}), scheme '{info.scheme}', exported by nanopos.",
        "",
        "Plug-in RC Gamma(s) = R(s) e^{-tau s} / (1 - Q(s) e^{-tau s}) (4.6) on the inner law's error (4.7):",
        "e = (W_a r) - y; z = delay line; [q, p] = [Q; R] z; the line takes e + q; u = inner(r, y - p).",
        f"Sample rate fs = {fs!r} Hz (T = {1.0 / fs!r} s): call {name}_step exactly once per sample.",
        "Discretisation: bilinear (Tustin) for Q, R, the reference prefilter and the inner law, as the",
        "Python kernel (python-control c2d); the delay tau = tau_p - tau_delta = "
        f"{p.modified_delay_s!r} s = {line.delay_samples!r} samples:",
        f"  {line.method} fractional delay of order {order}, bulk {bulk} samples; buffer {capacity} samples"
        f" (max_period_s = {p.max_period_s!r}).",
        f"States: prefilter {n_pre}, [Q; R] {n_qr}, inner law ({type(inner).__name__}) {n_in}, delay buffer"
        f" {capacity}{f' + {order} all-pass outputs' if thiran else ''}.",
        f"Precision: {precision}.",
        f"Tuned on stage preset {info.preset}. Parameters (SI) as exported:",
        *[f"  {k} = {v!r}" for k, v in info.params.items()],
        f"Live: reference_period_s and delay_advance_s through {name}_set_period (the node's range and the",
        "checks of RepetitiveControl.set_period; the taps recomputed in C, the delay history kept).",
        f"Live: the inner law's parameters through {name}_set_inner (the node's checks; its state kept, the",
        "reference-prefilter copy rebuilt and restarted, as RepetitiveLoop.set_params and refresh_inner do).",
        "BAKED IN: Q, W_T, k_T (new Butterworth designs); to change one, export again.",
    ]
    if info.stage_requirements:
        lines.append("The law relies on these stage settings (set them on the real signal chain):")
        lines += [f"  {k} = {v!r}" for k, v in info.stage_requirements.items()]
    lines += ["The output is not saturated here (see docs/export.md). No dynamic memory, no library calls."]
    if info.command:
        lines.append(f"Made by: {info.command}")
    comment = "/*\n" + "\n".join((" * " + ascii_text(text)).rstrip() for text in lines) + "\n */\n"
    header = comment + f"""#ifndef {macro}_H
#define {macro}_H

typedef {precision} {real};

#define {macro}_SAMPLE_RATE_HZ {fs!r}
#define {macro}_BUFFER {capacity}

/* The inner law's parameters ({type(inner).__name__}'s params, SI, the rc_controller node's names). */
typedef struct {{
{inner_members}
}} {name}_inner_params;

/* The law's state (about {8 if precision == 'double' else 4} x {capacity} bytes: make it static, not on a stack). */
typedef struct {{
    {real} taps[{order + 1}], den[{order + 1}]; /* the fractional delay (FractionalDelayLine) */
    long bulk;
    {real} period_s, delay_advance_s;  /* tau_p, tau_delta of the delay in use */
    {name}_inner_params ip;            /* the inner law's parameters in force */
    {real} iad[{n_in}][{n_in}], ibd[{n_in}][2], icd[{n_in}], idd[2];  /* its discrete law */
    {real} pad[{max(n_pre, 1)}][{max(n_pre, 1)}], pbd[{max(n_pre, 1)}][1], pcd[{max(n_pre, 1)}], pdd[1];  /* W_a copy */
    {real} pre[{max(n_pre, 1)}];
    {real} qr[{max(n_qr, 1)}];
    {real} inner[{max(n_in, 1)}];
    {real} yhist[{order}];
    {real} buf[{capacity}];
    long head;
}} {name}_state;

/* Load the exported period and put the law at rest (all states and the delay history 0). */
void {name}_init({name}_state *s);
/* Back to rest, the period kept. */
void {name}_reset({name}_state *s);
/* NULL if tau_p = period_s, tau_delta = delay_advance_s (s) are valid, else the reason (the node's checks). */
const char *{name}_check_period({real} period_s, {real} delay_advance_s);
/* The new period now (between two steps): NULL on success, the delay history kept; else the reason,
 * nothing changed. */
const char *{name}_set_period({name}_state *s, {real} period_s, {real} delay_advance_s);
/* The inner law's parameters this module was exported with. */
extern const {name}_inner_params {name}_exported_inner_params;
/* NULL if p is valid for the inner law, else the reason (the node's range, then the law's validation). */
const char *{name}_check_inner(const {name}_inner_params *p);
/* The inner law's new parameters now (between two steps): NULL on success; else the reason, nothing changed. */
const char *{name}_set_inner({name}_state *s, const {name}_inner_params *p);
/* One sample: u_k from r_k and y_k (m), then the state updates. */
{real} {name}_step({name}_state *s, {real} r, {real} y);

#endif /* {macro}_H */
"""
    body: list[str] = []
    if pre is None:
        body.append(f"    const {real} e = r - y;")
    else:
        # error(): r_f = float(c @ x) + float(d) * r; x = a @ x + b * r
        body += _state_lti_lines("p", "s->pre", n_pre, ["r"], "r_f", real)
        body.append(f"    const {real} e = r_f - y;")
    # plug_in(): z = taps @ buf[(head - bulk - i) % capacity] (- den[1:] @ yhist for Thiran)
    body.append("    long idx;")
    names = []
    for i in range(order + 1):
        body.append(f"    idx = s->head - s->bulk - {i}L;")
        body.append(f"    if (idx < 0) idx += {capacity}L;")
        body.append(f"    const {real} t{i} = s->buf[idx];")
        names.append(f"t{i}")
    z = " + ".join(f"s->taps[{i}] * t{i}" for i in range(order + 1))
    if thiran:
        z = f"({z}) - ({' + '.join(f's->den[{k + 1}] * s->yhist[{k}]' for k in range(order))})"
    body.append(f"    const {real} z = {z};")
    body += _lti_lines(aq, bq[:, None], cq, dq[:, None], "s->qr", ["z"], ["q", "p"], real, precision)
    if thiran:
        body += [f"    s->yhist[{k}] = s->yhist[{k - 1}];" for k in range(order - 1, 0, -1)]
        body.append("    s->yhist[0] = z;")
    body.append("    s->buf[s->head] = e + q;")
    body.append(f"    s->head = (s->head + 1L) % {capacity}L;")
    body.append(f"    const {real} y_inner = y - p;")
    body += _state_lti_lines("i", "s->inner", n_in, ["r", "y_inner"], "u", real)
    locals_ = ["r", "y", *[f"pre{i}" for i in range(n_pre)], *[f"qr{i}" for i in range(n_qr)],
               *[f"inner{i}" for i in range(n_in)], *names, "q", "p", "y_inner"]
    body += void_unused(body, locals_)
    body.append("    return u;")
    zero = "0.0" if precision == "double" else "0.0f"
    period_too_long = f"period_s exceeds max_period_s {p.max_period_s!r} s: the delay buffer cannot hold one period"
    delay_too_short = f"delay is below the {line.min_delay():.1f} samples a {line.method} line of order {order} needs"
    delay_too_long = (f"delay does not fit the buffer of {capacity} samples (at most {line.max_delay():.3f})")
    if thiran:  # bulk = max(1, round(d - N)) (round half to even, as Python's), a = thiran_coefficients(d - bulk)
        combs = [math.comb(order, k) * (-1) ** k for k in range(order + 1)]
        set_taps = "\n".join([
            f"    frac = d - (({real}){order}.0);",
            "    bulk = (long)frac; /* frac >= 0.5 here: truncation is floor */",
            f"    if (frac - ({real})bulk > HALF_ || (frac - ({real})bulk == HALF_ && (bulk % 2L) == 1L)) {{",
            "        ++bulk; /* round half to even */",
            "    }",
            "    if (bulk < 1L) bulk = 1L;",
            "    frac = d - (" + real + ")bulk; /* the fractional-delay filter's delay D */",
            f"    for (k = 0; k <= {order}; ++k) {{",
            f"        {real} prod = (({real})1.0);",
            f"        for (i = 0; i <= {order}; ++i) prod *= (frac - (({real}){order}.0) + (({real})i)) / "
            f"(frac - (({real}){order}.0) + (({real})k) + (({real})i));",
            "        s->den[k] = COMB_[k] * prod;",
            "    }",
            f"    for (k = 0; k <= {order}; ++k) s->taps[k] = s->den[{order} - k];",
        ])
        comb_text = ", ".join(f"(({real}){c}.0)" for c in combs)
        set_taps = f"    static const {real} COMB_[{order + 1}] = {{{comb_text}}};\n" + set_taps
    else:  # bulk = floor(d) - (L - 1)//2, taps = lagrange_coefficients(d - bulk, L)
        set_taps = "\n".join([
            f"    bulk = (long)d - {(order - 1) // 2}L; /* d > 0: truncation is floor */",
            "    frac = d - (" + real + ")bulk;",
            f"    for (n = 0; n <= {order}; ++n) s->taps[n] = (({real})1.0);",
            f"    for (k = 0; k <= {order}; ++k) {{",
            f"        for (n = 0; n <= {order}; ++n) {{",
            f"            if (n != k) s->taps[n] *= (frac - (({real})k)) / (({real})(n - k));",
            "        }",
            "    }",
        ])
    resets = [f"    for (i = 0; i < {max(n, 1)}; ++i) s->{field}[i] = ZERO;"
              for field, n in (("pre", n_pre), ("qr", n_qr), ("inner", n_in), ("yhist", order), ("buf", capacity))]
    inner_source = _inner_source(name, real, precision, inner, ispec, pre, ai, bi, ci, di)
    source = f"""/* {name}.c - see {name}.h. Generated: mirrors RepetitiveControl.step (laws/repetitive.py). */
#include "{name}.h"

#define ZERO (({real}){zero})
#define FS (({real}){_lit(fs, precision)})
#define MAX_PERIOD (({real}){_lit(p.max_period_s, precision)})
#define MIN_DELAY (({real}){_lit(line.min_delay(), precision)})
#define MAX_DELAY (({real}){_lit(line.max_delay(), precision)})
#define FINITE_(v) ((v) - (v) == ZERO) /* false for +-inf and NaN; no math.h */
#define HALF_ (({real})0.5)
#define HALF (({real})0.5)
#define ONE (({real})1.0)
#define DT (({real}){_lit(1.0 / fs, precision)})
#define TWO_PI (({real}){_lit(2.0 * math.pi, precision)})
{inner_source}
void {name}_reset({name}_state *s)
{{
    long i;
{chr(10).join(resets)}
    s->head = 0;
}}

static const {real} TAPS0[{order + 1}] = {{{", ".join(_lit(v, precision) for v in taps)}}};
static const {real} DEN0[{order + 1}] = {{{", ".join(_lit(v, precision) for v in np.asarray(line.denominator))}}};

void {name}_init({name}_state *s)
{{
    int i;
    for (i = 0; i < {order + 1}; ++i) {{
        s->taps[i] = TAPS0[i];
        s->den[i] = DEN0[i];
    }}
    s->bulk = {bulk}L;
    s->period_s = {_lit(p.period_s, precision)};
    s->delay_advance_s = {_lit(p.delay_advance_s, precision)};
    load_inner_(s);
    {name}_reset(s);
}}

const char *{name}_check_period({real} period_s, {real} delay_advance_s)
{{
    {real} d;
    if (!FINITE_(period_s)) {{ /* the node's ranges: reference_period_s (0, 1e3] s, delay_advance_s [0, 1e3] s */
        return "reference_period_s must be finite";
    }}
    if (period_s < ZERO) {{
        return "reference_period_s is below its minimum 0 s";
    }}
    if (period_s > (({real})1000.0)) {{
        return "reference_period_s is above its maximum 1000 s";
    }}
    if (!FINITE_(delay_advance_s)) {{
        return "delay_advance_s must be finite";
    }}
    if (delay_advance_s < ZERO) {{
        return "delay_advance_s is below its minimum 0 s";
    }}
    if (delay_advance_s > (({real})1000.0)) {{
        return "delay_advance_s is above its maximum 1000 s";
    }}
    if (!(period_s > ZERO)) {{ /* RepetitiveParams.validated, as the node builds the new params */
        return "period_s must be finite and > 0 (4.6), (4.10)";
    }}
    if (period_s > MAX_PERIOD) {{
        return "{period_too_long}";
    }}
    if (!(ZERO <= delay_advance_s && delay_advance_s < period_s)) {{ /* RepetitiveParams.validated */
        return "delay_advance_s must lie in [0, period_s) (tau_delta in (0, tau_p), sec. 4.4.2)";
    }}
    d = (period_s - delay_advance_s) * FS; /* FractionalDelayLine.set_delay */
    if (d < MIN_DELAY) {{
        return "{delay_too_short}";
    }}
    if (d > MAX_DELAY) {{
        return "{delay_too_long}";
    }}
    return 0;
}}

const char *{name}_set_period({name}_state *s, {real} period_s, {real} delay_advance_s)
{{
    const char *reason = {name}_check_period(period_s, delay_advance_s);
    {real} d, frac;
    long bulk;
    int n, k, i;
    if (reason) {{
        return reason;
    }}
    d = (period_s - delay_advance_s) * FS;
{set_taps}
    s->bulk = bulk;
    s->period_s = period_s;
    s->delay_advance_s = delay_advance_s;
    (void)frac;
    (void)n;
    (void)k;
    (void)i;
    return 0;
}}

{real} {name}_step({name}_state *s, {real} r, {real} y)
{{
{chr(10).join(body)}
}}
"""
    main = example_main(name, real, precision, ["r", "y"],
                        f"A real-time loop calls {name}_step from its sample ISR or RT thread instead "
                        "(docs/export.md).", static_state=True)
    return {f"{name}.h": header, f"{name}.c": source, "main.c": main}


def _matrix_text(m: Any, precision: str) -> str:
    m = np.atleast_1d(np.asarray(m, dtype=float))
    if m.ndim == 1:
        return "{" + ", ".join(_lit(v, precision) for v in m) + "}"
    return "{" + ", ".join(_matrix_text(row, precision) for row in m) + "}"


def _inner_source(name: str, real: str, precision: str, inner: Any, spec: Any, pre: Any,
                  ai: NDArray[np.float64], bi: NDArray[np.float64], ci: NDArray[np.float64],
                  di: NDArray[np.float64]) -> str:
    """The C of the inner law's live parameters: its exported values and matrices, check_inner and
    set_inner (as RepetitiveLoop.set_params: inner.set_params, then refresh_inner's new prefilter copy)."""
    from scipy import signal

    n_in = ai.shape[0]
    params = dataclasses.asdict(inner.params)
    lit = lambda v: _lit(float(v), precision)  # noqa: E731
    exported = ",\n".join([f"    {lit(params[f.name])} /* {f.name} */" for f in spec.fields]
                          + [f"    {lit(params[f]) if t == 'real' else int(params[f])} /* {f} */"
                             for f, t in spec.fixed])
    n_pre = 0 if pre is None else int(np.asarray(pre[0]).shape[0])
    lines = [f"const {name}_inner_params {name}_exported_inner_params = {{", exported, "};", "",
             f"static const {real} IAD0[{n_in}][{n_in}] = {_matrix_text(ai, precision)};",
             f"static const {real} IBD0[{n_in}][2] = {_matrix_text(bi, precision)};",
             f"static const {real} ICD0[{n_in}] = {_matrix_text(ci[0], precision)};",
             f"static const {real} IDD0[2] = {_matrix_text(di[0], precision)};"]
    pre_build: list[str] = []
    if pre is not None:
        a_p, b_p, c_p, d_p = (np.asarray(m, dtype=float) for m in pre)
        lines += [f"static const {real} PAD0[{n_pre}][{n_pre}] = {_matrix_text(a_p, precision)};",
                  f"static const {real} PBD0[{n_pre}][1] = {_matrix_text(b_p[:, None], precision)};",
                  f"static const {real} PCD0[{n_pre}] = {_matrix_text(c_p, precision)};",
                  f"static const {real} PDD0[1] = {{{lit(float(d_p))}}};"]
        # reference_prefilter(): the unit Butterworth of the fixed filter_order (scipy butter + tf2ss), ×ω_c
        b, a = signal.butter(int(inner.params.filter_order), 1.0, btype="low", analog=True)
        an, bn, cn, dn = (np.asarray(m, dtype=float) for m in signal.tf2ss(b, a))
        lines += [f"static const {real} AN_[{n_pre}][{n_pre}] = {_matrix_text(an, precision)};",
                  f"static const {real} BN_[{n_pre}] = {_matrix_text(bn[:, 0], precision)};",
                  f"static const {real} CN_[{n_pre}] = {_matrix_text(cn[0], precision)};",
                  f"static const {real} DN_ = {lit(dn[0, 0])};"]
        lines.append(tustin_c(n_pre, 1, real, "_p"))
        pre_build = [
            f"    for (i = 0; i < {n_pre}; ++i) {{ /* reference_prefilter(): A = w A_n, B = w B_n */",
            f"        for (j = 0; j < {n_pre}; ++j) pac[i][j] = w * AN_[i][j];",
            "        pbc[i][0] = w * BN_[i];",
            "        pcc[i] = CN_[i];",
            "    }",
            "    pdc[0] = DN_;",
            "    if (!tustin_p_(pac, pbc, pcc, pdc, pad, pbd, pcd, pdd)) {",
            '        return "the reference prefilter\'s discretisation failed";',
            "    }",
        ]
    lines.append(tustin_c(n_in, 2, real, "_i"))
    copy_pre = [f"    for (i = 0; i < {n_pre}; ++i) {{",
                f"        for (j = 0; j < {n_pre}; ++j) s->pad[i][j] = {{src}}AD[i][j];",
                "        s->pbd[i][0] = {src}BD[i][0];",
                "        s->pcd[i] = {src}CD[i];",
                "    }",
                "    s->pdd[0] = {src}DD[0];"] if pre is not None else []
    lines += [
        f"static void load_inner_({name}_state *s)",
        "{",
        "    int i, j;",
        f"    s->ip = {name}_exported_inner_params;",
        f"    for (i = 0; i < {n_in}; ++i) {{",
        f"        for (j = 0; j < {n_in}; ++j) s->iad[i][j] = IAD0[i][j];",
        "        for (j = 0; j < 2; ++j) s->ibd[i][j] = IBD0[i][j];",
        "        s->icd[i] = ICD0[i];",
        "    }",
        "    for (j = 0; j < 2; ++j) s->idd[j] = IDD0[j];",
        *[line.replace("{src}", "P").replace("AD[", "AD0[").replace("BD[", "BD0[").replace("CD[", "CD0[")
          .replace("DD[", "DD0[") for line in copy_pre],
        "}",
        "",
        f"const char *{name}_check_inner(const {name}_inner_params *p)",
        "{",
        *check_lines(spec, real, precision, f"{name}_exported_inner_params"),
        "    return 0;",
        "}",
        "",
        f"const char *{name}_set_inner({name}_state *s, const {name}_inner_params *p)",
        "{",
        f"    const char *reason = {name}_check_inner(p);",
        f"    {real} ac[{n_in}][{n_in}], bc[{n_in}][2], cc[{n_in}], dc[2], ad[{n_in}][{n_in}], bd[{n_in}][2], "
        f"cd[{n_in}], dd[2];",
        *([f"    {real} pac[{n_pre}][{n_pre}], pbc[{n_pre}][1], pcc[{n_pre}], pdc[1], pad[{n_pre}][{n_pre}], "
           f"pbd[{n_pre}][1], pcd[{n_pre}], pdd[1];"] if pre is not None else []),
        f"    {name}_inner_params old;",
        f"    {real} w;",
        "    int i, j;",
        "    if (reason) {",
        "        return reason;",
        "    }",
        f"    for (i = 0; i < {n_in}; ++i) {{ /* the inner law's controller_lti() */",
        f"        for (j = 0; j < {n_in}; ++j) ac[i][j] = ZERO;",
        "        for (j = 0; j < 2; ++j) bc[i][j] = ZERO;",
        "        cc[i] = ZERO;",
        "    }",
        "    for (j = 0; j < 2; ++j) dc[j] = ZERO;",
        "    w = ZERO;",
        *[f"    {line.replace('{real}', real)}" for line in spec.build],
        "    if (!tustin_i_(ac, bc, cc, dc, ad, bd, cd, dd)) {",
        '        return "the discretisation failed (I - (T/2) A singular or a non-finite entry)";',
        "    }",
        *(["    w = TWO_PI * p->filter_cutoff_hz;"] + pre_build if pre is not None else []),
        "    old = s->ip;",
        "    (void)old;",
        "    (void)w;",
        f"    for (i = 0; i < {n_in}; ++i) {{",
        f"        for (j = 0; j < {n_in}; ++j) s->iad[i][j] = ad[i][j];",
        "        for (j = 0; j < 2; ++j) s->ibd[i][j] = bd[i][j];",
        "        s->icd[i] = cd[i];",
        "    }",
        "    for (j = 0; j < 2; ++j) s->idd[j] = dd[j];",
        *[line.replace("{src}", "p").replace("s->pad[i][j] = pAD[i][j]", "s->pad[i][j] = pad[i][j]")
          .replace("pBD[i][0]", "pbd[i][0]").replace("pCD[i]", "pcd[i]").replace("pDD[0]", "pdd[0]")
          for line in copy_pre],
        *([f"    for (i = 0; i < {n_pre}; ++i) s->pre[i] = ZERO; /* refresh_inner: the copy restarts */"]
          if pre is not None else []),
        "    s->ip = *p;",
        *[f"    {line.replace('s->x[', 's->inner[')}" for line in spec.after],
        "    return 0;",
        "}",
        "",
    ]
    return "\n".join(lines)
