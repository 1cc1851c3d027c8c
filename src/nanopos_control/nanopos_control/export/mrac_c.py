"""C99 code of the indirect MRAC of chapter 6 (`nanopos_ident.laws.mrac.ModelReferenceAdaptiveControl`),
written by hand to mirror its step, its adaptive law and its θ_p → θ̄_c map (issue 25 item 2).

What one sample does, as the Python kernel:

* the control law (E.1) on the filter bank [α/Λ v, α/Λ y, ∫v] (Tustin, 13 states, baked), the
  algebraic loop solved with the folded gains v = (w_x·x + w_y y + c_0 r)/den, u = (1/s) v (§6.4.1);
  a non-finite input holds the last command; |u| beyond `command_limit_v` holds it and restarts the
  law and the adaptive law from θ_p(0) (the kernel's `_recover`);
* the regressor of §6.4.2: z = s² W_p y_m, φ = [W_r W_a W_p u, −s W_p y_m, −W_p y_m] (the kernel's
  ZOH and FOH discrete filters, baked);
* the integral adaptive law (D.5)–(D.6): one classical RK4 step of θ̇ = −Γ(Rθ + Q), Ṙ, Q̇ (and the cost
  terms S, W) with φ, z linearly interpolated over the sample, then the projection to the box;
* every `controller_update_samples` samples (and at `<name>_update_controller`, which the node calls at
  every frame boundary) the checks of `_update_law` — the normalised trace of R against 10/κ_f, the
  stiffness λ_max(ΓR)·T_s against 0.9·2.785 (RK4's bound), the estimate rate, projected or rejected
  samples since the last check — and the map θ_p → θ̄_c (E.5)–(E.6): the Sylvester system
  S(a_1, a_0) θ̄ = p(a_1, a_0), affine in (a_1, a_0) (13×13, its three pieces baked), solved by LU with
  partial pivoting, and θ̄_c folded into (w_x, w_y, c_0, den).

One difference, on purpose: the Python kernel buffers the samples of a frame and runs the regressor
and the adaptive law over them at the update (its compiled batch face); the C runs them per sample, so
the cost is spread evenly over the samples (no burst every N samples in the ISR). The numbers are the
same — except after a non-finite regressor value, where the kernel skips the whole buffered block and
the C only that sample.

Live (`<name>_set_params`, as `MracParams`' in-place changes — adaptive-law tuning, bounds, the
adaptive flag, the update interval, the guards): see `LIVE`. Structural settings (the cut-offs,
theta0, the pre-filter's frequency, order and band gain) rebuild the law in the kernel; here they are
baked: export again.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_control.export.lti_c import PRECISIONS, ascii_text, c_identifier, example_main
from nanopos_control.export.schemes import ExportInfo

# (field of the mrac_controller node, rule) of the live parameters; the node's ranges are copied from
# nanopos_ident/nodes/mrac_controller_node.py docs (a test compares them)
LIVE = ("adaptive_gain_thesis", "forgetting_factor", "alpha0", "bounds_lower", "bounds_upper", "adaptive",
        "controller_update_samples", "command_limit_v", "max_estimate_rate")
# (field, unit, minimum, maximum) of the node's descriptors (mrac_controller_node.py docs) for the scalars
RANGES = (("forgetting_factor", "1/s", 0.0, 1e6), ("alpha0", "-", 0.0, 1e6),
          ("controller_update_samples", "samples", 0, 10**7), ("command_limit_v", "V", 0.0, 1e6),
          ("max_estimate_rate", "1/s", 0.0, 1e9))
RK4_STABILITY_LIMIT = 2.785  # nanopos_ident.laws.mrac: λ·T_s bound of classical RK4 on the real axis
STABILITY_MARGIN = 0.9


def _lit(value: float, precision: str) -> str:
    if math.isinf(value):
        return ("HUGE_VAL" if precision == "double" else "HUGE_VALF") if value > 0 else \
            ("(-HUGE_VAL)" if precision == "double" else "(-HUGE_VALF)")
    if not math.isfinite(value):
        raise ValueError(f"a constant is {value}: the law cannot be exported")
    if precision == "double":
        return repr(float(value))
    return f"{float(np.float32(value)):.9e}f"


def _array(values: NDArray[np.float64], precision: str) -> str:
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        return "{" + ", ".join(_lit(float(v), precision) for v in values) + "}"
    return "{\n    " + ",\n    ".join(_array(row, precision) for row in values) + "\n}"


def export_mrac_c(law: Any, info: ExportInfo, precision: str = "double", name: str | None = None) -> dict[str, str]:
    """{file name: text} of `<name>.h`, `<name>.c` and `main.c` for a ModelReferenceAdaptiveControl."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    name = c_identifier(name or f"nanopos_{info.scheme}")
    macro = name.upper()
    real = f"{name}_real"
    sfx = "" if precision == "double" else "f"
    lit = lambda v: _lit(float(v), precision)  # noqa: E731
    arr = lambda v: _array(v, precision)  # noqa: E731
    p = law.params
    fs = float(law.sample_rate_hz)
    reg = law.regressor
    uf, yf = reg.input_filter, reg.output_filter
    mapping = law.mapping
    g0 = law.map_gains(np.asarray(p.theta0, dtype=float))  # the gains at θ_p(0), whatever the law has learnt since
    if isinstance(g0, str):
        raise ValueError(f"theta0 gives no model reference law: {g0}")
    n = law.order  # 6: α/Λ of degree 5 over Λ of degree 6
    nb = law.filter_bank[0].shape[0]  # 2n + 1
    nu, ny = uf.a.shape[0], yf.a.shape[0]
    ns = mapping.sylvester_terms[0][0].shape[0]  # 13 unknowns of (E.6)
    w = mapping.frequency_scale
    _, _, cd, dd = law.filter_bank
    settings = info.params
    lines = [
        f"{name} - {info.title} (thesis {info.thesis_section}), scheme '{info.scheme}', exported by nanopos.",
        "",
        "Indirect MRAC (E.1), sec. 6.4.1: v = theta_1' (alpha/Lambda) v + theta_2' (alpha/Lambda) y + theta_3 y",
        "+ c_0 r, u = (1/s) v; theta_c from the estimate theta_p = (b_0, a_1, a_0) by (E.5)-(E.6) every",
        f"controller_update_samples samples and at {name}_update_controller (call it at your frame",
        "boundaries as the node does, or never: the automatic updates suffice). Adaptive law: the integral",
        "law (D.5)-(D.6) by one RK4 step per sample on the regressor of sec. 6.4.2, projected to the bounds.",
        f"Sample rate fs = {fs!r} Hz (T = {1.0 / fs!r} s), fixed: call {name}_step once per sample.",
        "Discretisation: the filter bank by Tustin, the regressor filters by ZOH (u) and FOH (y), as the",
        "Python kernel (nanopos_ident.laws.mrac); the adaptive law by classical RK4, phi and z linear over T.",
        f"Inputs r, y (m); output u (V, amplifier-output scale). Precision: {precision}.",
        f"Tuned on stage preset {info.preset}; the mrac_controller node's parameters (SI):",
        *[f"  {k} = {v!r}" for k, v in settings.items()],
        f"Live through {name}_set_params (the node's checks; a refusal keeps the old values): "
        + ", ".join(LIVE[:4]) + ",",
        "  " + ", ".join(LIVE[4:]) + ".",
        "Baked in (they rebuild the law in the kernel; export again): theta0, the three cut-offs,",
        "reference_frequency_hz, prefilter_order, band2_gain.",
        "Per-sample adaptive law (the kernel runs it in blocks at the updates: the same numbers, see",
        "docs/export.md).",
    ]
    if info.stage_requirements:
        lines.append("The law relies on these stage settings (set them on the real signal chain):")
        lines += [f"  {k} = {v!r}" for k, v in info.stage_requirements.items()]
    lines += ["The output is not clamped here (command_limit_v only detects a diverging loop).",
              "No dynamic memory; math.h only (sqrt, acos, cos, fabs, isfinite)."]
    if info.command:
        lines.append(f"Made by: {info.command}")
    comment = "/*\n" + "\n".join((" * " + ascii_text(line)).rstrip() for line in lines) + "\n */\n"
    header = comment + f"""#ifndef {macro}_H
#define {macro}_H

typedef {precision} {real};

#define {macro}_SAMPLE_RATE_HZ {fs!r}

/* The live parameters (the mrac_controller node's names and units: Gamma and alpha0 in the thesis'
 * micrometre units, sec. 6.4.2; max_estimate_rate 0 = off). */
typedef struct {{
    {real} adaptive_gain_thesis[3];
    {real} forgetting_factor;
    {real} alpha0;
    {real} bounds_lower[3];
    {real} bounds_upper[3];
    int adaptive;
    long controller_update_samples;
    {real} command_limit_v;
    {real} max_estimate_rate;
}} {name}_params;

/* Status levels of {name}_update_controller, as MracStatus.level */
#define {macro}_OK 0
#define {macro}_WARN 1
#define {macro}_ERROR 2

typedef struct {{
    {name}_params p;
    /* derived from p (IntegralAdaptiveParams in SI) */
    {real} gamma[3], nw[3], weight[3], lower[3], upper[3], max_rate;
    /* control law: bank state, folded gains of theta_c, the theta_p they come from */
    {real} x[{nb}];
    {real} w_x[{nb}], w_y, c0, den, theta_used[3];
    {real} u_last;
    long k, k_mapped;
    /* regressor filters */
    {real} xu[{nu}], xy[{ny}];
    /* adaptive law: [theta(3), R(9), Q(3), S, W], the previous sample's [phi, z] */
    {real} st[17], prev[4];
    int has_prev;
    long est_projected, est_rejected;    /* since the adaptive law's last restart */
    long last_projected, last_rejected;  /* the same at the last check */
    long updates, rejected_updates, projected_samples, rejected_samples;
    int level;                           /* worst level since the last {name}_update_controller */
    const char *reason;                  /* its latest reason ("" when ok) */
}} {name}_state;

extern const {name}_params {name}_exported_params;

/* Load {name}_exported_params and start at rest with theta_p(0). */
void {name}_init({name}_state *s);
/* Bank, regressor and adaptive law back to the start (theta_p(0)), parameters kept. */
void {name}_reset({name}_state *s);
/* One sample: u_k from r_k, y_k (m); the adaptive law advances; an automatic update every N samples. */
{real} {name}_step({name}_state *s, {real} r, {real} y);
/* The frame boundary: checks and map theta_p -> theta_c now; returns the level of the frame
 * ({macro}_OK/WARN/ERROR) and sets *reason (may be NULL) to its reason. */
int {name}_update_controller({name}_state *s, const char **reason);
/* NULL if p is valid, else the reason (the node's checks). */
const char *{name}_check_params(const {name}_params *p);
/* Apply p now (between two steps): NULL on success, states kept; else the reason, nothing changed. */
const char *{name}_set_params({name}_state *s, const {name}_params *p);

#endif /* {macro}_H */
"""
    exported = {
        "adaptive_gain_thesis": "{" + ", ".join(lit(v) for v in settings["adaptive_gain_thesis"]) + "}",
        "forgetting_factor": lit(settings["forgetting_factor"]),
        "alpha0": lit(settings["alpha0"]),
        "bounds_lower": "{" + ", ".join(lit(v) for v in settings["bounds_lower"]) + "}",
        "bounds_upper": "{" + ", ".join(lit(v) for v in settings["bounds_upper"]) + "}",
        "adaptive": str(int(bool(settings["adaptive"]))),
        "controller_update_samples": f"{int(settings['controller_update_samples'])}L",
        "command_limit_v": lit(settings["command_limit_v"]),
        "max_estimate_rate": lit(settings["max_estimate_rate"]),
    }
    ranges = []
    for field in ("adaptive_gain_thesis", "bounds_lower", "bounds_upper"):  # check_value: every element finite
        ranges += [f"    if (!FINITE_(p->{field}[{i}])) {{\n        return \"{field}[{i}] must be finite\";\n    }}"
                   for i in range(3)]
    for field, unit, minimum, maximum in RANGES:  # the node's descriptor ranges first, as the node checks
        ranges.append(f"    if (!FINITE_((({real})p->{field}))) {{\n        return \"{field} must be finite\";\n    }}")
        ranges.append(f"    if (p->{field} < {lit(minimum)}) {{\n        return \"{field} is below its minimum "
                      f"{minimum:g} {unit}\";\n    }}")
        ranges.append(f"    if (p->{field} > {lit(maximum)}) {{\n        return \"{field} is above its maximum "
                      f"{maximum:g} {unit}\";\n    }}")
    exported_text = ",\n".join(f"    {v} /* {k} */" for k, v in exported.items())
    math_f = {fn: fn + sfx for fn in ("sqrt", "acos", "cos", "fabs")}
    length_unit = float(p.length_unit)
    s_inv = 1.0 / np.array([1.0, length_unit, length_unit])  # regressor_scale: gain_matrix_to_si
    source = f"""/* {name}.c - see {name}.h. Generated: mirrors ModelReferenceAdaptiveControl
 * (nanopos_ident/laws/mrac.py), IntegralAdaptiveLaw (integral_adaptive.py), RegressorFilter (regressor.py),
 * ModelReferenceMap (nanopos_control/laws/model_reference.py). */
#include <math.h>
#include "{name}.h"

#define ZERO (({real})0.0)
#define ONE (({real})1.0)
#define HALF (({real})0.5)
#define DT (({real}){lit(1.0 / fs)})
#define FS (({real}){lit(fs)})
#define NB {nb}
#define NU {nu}
#define NY {ny}
#define NS {ns}
#define NP {n}
#define TINY (({real}){'1e-300' if precision == 'double' else '1e-37f'})

const {name}_params {name}_exported_params = {{
{exported_text}
}};

/* control law: the Tustin filter bank [alpha/Lambda v, alpha/Lambda y, int v] from [v, y] (E.1), sec. 6.4.1 */
static const {real} AD[NB][NB] = {arr(law.filter_bank[0])};
static const {real} BD[NB][2] = {arr(law.filter_bank[1])};
static const {real} CU[NB] = {arr(cd[-1])}; /* u = C_u x + D_u v */
static const {real} DU = {lit(dd[-1, 0])};
static const {real} C1[NP][NB] = {arr(cd[:n])};
static const {real} C2[NP][NB] = {arr(cd[n:2 * n])};
static const {real} D1[NP][2] = {arr(dd[:n])};
static const {real} D2[NP][2] = {arr(dd[n:2 * n])};
/* the gains of theta_c at theta_p(0), as the kernel computed them */
static const {real} W_X0[NB] = {arr(g0.w_x)};
static const {real} W_Y0 = {lit(g0.w_y)}, C00 = {lit(g0.c0)}, DEN0 = {lit(g0.den)};
static const {real} THETA0[3] = {arr(np.asarray(p.theta0, dtype=float))};
/* theta_p(0) projected to the exported bounds (IntegralAdaptiveLaw._initial_state) */
/* map (E.5)-(E.6): S = S0 + (a_1/w) S1 + (a_0/w^2) S2, p likewise (ModelReferenceMap._s, ._p) */
static const {real} S0[NS][NS] = {arr(mapping.sylvester_terms[0][0])};
static const {real} S1[NS][NS] = {arr(mapping.sylvester_terms[0][1])};
static const {real} S2[NS][NS] = {arr(mapping.sylvester_terms[0][2])};
static const {real} P0[NS] = {arr(mapping.sylvester_terms[1][0])};
static const {real} P1[NS] = {arr(mapping.sylvester_terms[1][1])};
static const {real} P2[NS] = {arr(mapping.sylvester_terms[1][2])};
static const {real} W_SCALE = {lit(w)}, W_SCALE2 = {lit(w ** 2)}, W_SCALE3 = {lit(w ** 3)};
static const {real} FC4 = {lit((mapping.filter_cutoff / w) ** 4)}; /* (omega_c/w)^4 of k_p = b_0 omega_c^4 */
static const {real} K_M = {lit(mapping.k_m)};
/* regressor: u path W_r W_a W_p (ZOH), y path [s^2 W_p, s W_p, W_p] (FOH) */
static const {real} UA[NU][NU] = {arr(uf.a)};
static const {real} UB[NU] = {arr(uf.b[:, 0])};
static const {real} UC[NU] = {arr(uf.c[0])};
static const {real} UDD = {lit(uf.d[0, 0])};
static const {real} YA[NY][NY] = {arr(yf.a)};
static const {real} YB[NY] = {arr(yf.b[:, 0])};
static const {real} YC[3][NY] = {arr(yf.c)};
static const {real} YD[3] = {arr(yf.d[:, 0])};
static const {real} S_INV[3] = {arr(s_inv)}; /* 1/regressor_scale(length_unit): gain_matrix_to_si */

#define FINITE_(v) (isfinite(v))

static void flag_({name}_state *s, int level, const char *reason)
{{
    if (level >= s->level) {{ /* MracStatus: the worst level, its latest reason */
        s->level = level;
        s->reason = reason;
    }}
}}

/* derived tuning of p: IntegralAdaptiveParams in SI (MracParams.estimator_params) */
static void derive_({name}_state *s)
{{
    int i;
    for (i = 0; i < 3; ++i) {{
        s->gamma[i] = s->p.adaptive_gain_thesis[i] * (S_INV[i] * S_INV[i]);
        s->nw[i] = s->p.alpha0 * (S_INV[i] * S_INV[i]);
        s->weight[i] = {math_f['sqrt']}(s->nw[i]);
        s->lower[i] = s->p.bounds_lower[i];
        s->upper[i] = s->p.bounds_upper[i];
    }}
    s->max_rate = s->p.max_estimate_rate > ZERO ? s->p.max_estimate_rate : ({real}){_lit(math.inf, precision)};
}}

static void project_({name}_state *s, {real} *theta, int *code)
{{
    int i;
    for (i = 0; i < 3; ++i) {{ /* project_step */
        if (theta[i] < s->lower[i]) {{
            theta[i] = s->lower[i];
            *code |= 1 << i;
        }} else if (theta[i] > s->upper[i]) {{
            theta[i] = s->upper[i];
            *code |= 8 << i;
        }}
    }}
}}

/* IntegralAdaptiveLaw.reset(theta0): R = Q = S = W = 0, theta projected, no previous sample */
static void estimator_reset_({name}_state *s, const {real} theta[3])
{{
    int i, code = 0;
    for (i = 0; i < 17; ++i) s->st[i] = ZERO;
    for (i = 0; i < 3; ++i) s->st[i] = theta[i];
    project_(s, s->st, &code);
    s->has_prev = 0;
    s->est_projected = s->est_rejected = 0;
}}

/* _rhs of integral_adaptive.py: (D.5)-(D.6) */
static void rhs_(const {name}_state *s, const {real} *x, const {real} *phi, {real} z, {real} *ds)
{{
    const {real} kappa = s->p.forgetting_factor;
    const {real} m2 = ONE + s->nw[0] * (phi[0] * phi[0]) + s->nw[1] * (phi[1] * phi[1])
                      + s->nw[2] * (phi[2] * phi[2]);
    int i, j;
    for (i = 0; i < 3; ++i) {{
        const {real} r_theta = x[3 + 3 * i] * x[0] + x[4 + 3 * i] * x[1] + x[5 + 3 * i] * x[2];
        ds[i] = -s->gamma[i] * (r_theta + x[12 + i]);
        for (j = 0; j < 3; ++j) {{
            ds[3 + 3 * i + j] = -kappa * x[3 + 3 * i + j] + phi[i] * phi[j] / m2;
        }}
        ds[12 + i] = -kappa * x[12 + i] - z * phi[i] / m2;
    }}
    ds[15] = -kappa * x[15] + z * z / m2;
    ds[16] = -kappa * x[16] + ONE;
}}

/* ial_step: RK4 over one sample, phi and z linear (hold "linear"); the status bits of projection.py */
static int ial_step_({name}_state *s, const {real} *cur)
{{
    {real} pm[3], zm, k1[17], k2[17], k3[17], k4[17], t[17], nw_[17];
    const {real} *p0 = s->prev, *p1 = cur;
    const {real} z0 = s->prev[3], z1 = cur[3];
    int i, code = 0;
    for (i = 0; i < 3; ++i) pm[i] = HALF * (p0[i] + p1[i]);
    zm = HALF * (z0 + z1);
    rhs_(s, s->st, p0, z0, k1);
    for (i = 0; i < 17; ++i) t[i] = s->st[i] + HALF * DT * k1[i];
    rhs_(s, t, pm, zm, k2);
    for (i = 0; i < 17; ++i) t[i] = s->st[i] + HALF * DT * k2[i];
    rhs_(s, t, pm, zm, k3);
    for (i = 0; i < 17; ++i) t[i] = s->st[i] + DT * k3[i];
    rhs_(s, t, p1, z1, k4);
    for (i = 0; i < 17; ++i) {{
        nw_[i] = s->st[i] + DT / (({real})6.0) * (k1[i] + (({real})2.0) * k2[i] + (({real})2.0) * k3[i] + k4[i]);
        if (!FINITE_(nw_[i])) {{
            return 64; /* CODE_NONFINITE: keep the last good state */
        }}
    }}
    project_(s, nw_, &code);
    for (i = 0; i < 17; ++i) s->st[i] = nw_[i];
    return code;
}}

/* the regressor and the adaptive law for one sample (u_k, y_k) */
static void adapt_({name}_state *s, {real} u, {real} y)
{{
    {real} xn[NU > NY ? NU : NY], zy[3], cur[4], acc, phi_u;
    int i, j, code;
    acc = ZERO; /* ss_step of prefilters.py: C x + D u, then x = A x + B u */
    for (j = 0; j < NU; ++j) acc += UC[j] * s->xu[j];
    acc += UDD * u;
    phi_u = acc;
    for (i = 0; i < NU; ++i) {{
        acc = ZERO;
        for (j = 0; j < NU; ++j) acc += UA[i][j] * s->xu[j];
        acc += UB[i] * u;
        xn[i] = acc;
    }}
    for (i = 0; i < NU; ++i) s->xu[i] = xn[i];
    for (i = 0; i < 3; ++i) {{
        acc = ZERO;
        for (j = 0; j < NY; ++j) acc += YC[i][j] * s->xy[j];
        acc += YD[i] * y;
        zy[i] = acc;
    }}
    for (i = 0; i < NY; ++i) {{
        acc = ZERO;
        for (j = 0; j < NY; ++j) acc += YA[i][j] * s->xy[j];
        acc += YB[i] * y;
        xn[i] = acc;
    }}
    for (i = 0; i < NY; ++i) s->xy[i] = xn[i];
    cur[0] = phi_u;   /* W_r W_a W_p u */
    cur[1] = -zy[1];  /* -s W_p y_m */
    cur[2] = -zy[2];  /* -W_p y_m */
    cur[3] = zy[0];   /* z = s^2 W_p y_m */
    for (i = 0; i < 4; ++i) {{
        if (!FINITE_(cur[i])) {{
            for (j = 0; j < NU; ++j) s->xu[j] = ZERO;
            for (j = 0; j < NY; ++j) s->xy[j] = ZERO;
            flag_(s, 2, "non-finite regressor: pre-filter states reset, sample skipped");
            return;
        }}
    }}
    if (s->has_prev) {{
        code = ial_step_(s, cur);
        if (code & 64) {{
            ++s->est_rejected;
        }} else if (code & 63) {{
            ++s->est_projected;
        }}
    }}
    for (i = 0; i < 4; ++i) s->prev[i] = cur[i];
    s->has_prev = 1;
}}

/* _map: theta_p -> theta_c (E.5)-(E.6) folded into the bank; NULL or the reason it failed */
static const char *map_(const {real} theta[3], {real} w_x[NB], {real} *w_y, {real} *c0, {real} *den)
{{
    {real} a[NS][NS], x[NS], th1[NP], th2[NP], th3, k_p, a1s, a0s, big, mag, t, acc;
    int i, j, k, best;
    const {real} b0 = theta[0], a1 = theta[1], a0 = theta[2];
    if (!(FINITE_(b0) && FINITE_(a1) && FINITE_(a0))) {{
        return "non-finite estimate";
    }}
    k_p = b0 * FC4 / W_SCALE3; /* b_0 omega_c^4 / w^7 in s' */
    if (!(FINITE_(k_p) && k_p != ZERO)) {{
        return "plant must be finite with b0 != 0 (E.5)";
    }}
    a1s = a1 / W_SCALE;
    a0s = a0 / W_SCALE2;
    for (i = 0; i < NS; ++i) {{
        for (j = 0; j < NS; ++j) a[i][j] = S0[i][j] + a1s * S1[i][j] + a0s * S2[i][j];
        x[i] = P0[i] + a1s * P1[i] + a0s * P2[i];
    }}
    for (k = 0; k < NS; ++k) {{ /* LU with partial pivoting, as LAPACK's dgesv */
        best = k;
        big = {math_f['fabs']}(a[k][k]);
        for (i = k + 1; i < NS; ++i) {{
            mag = {math_f['fabs']}(a[i][k]);
            if (mag > big) {{
                big = mag;
                best = i;
            }}
        }}
        if (big == ZERO || !FINITE_(big)) {{
            return "singular matrix (E.6)";
        }}
        if (best != k) {{
            for (j = 0; j < NS; ++j) {{
                t = a[k][j];
                a[k][j] = a[best][j];
                a[best][j] = t;
            }}
            t = x[k];
            x[k] = x[best];
            x[best] = t;
        }}
        for (i = k + 1; i < NS; ++i) {{
            a[i][k] /= a[k][k];
            for (j = k + 1; j < NS; ++j) a[i][j] -= a[i][k] * a[k][j];
            x[i] -= a[i][k] * x[k];
        }}
    }}
    for (i = NS - 1; i >= 0; --i) {{
        for (j = i + 1; j < NS; ++j) x[i] -= a[i][j] * x[j];
        x[i] /= a[i][i];
    }}
    for (i = 0; i < NS; ++i) {{
        if (!FINITE_(x[i])) {{
            return "(E.6) gave non-finite control-law parameters";
        }}
    }}
    for (i = 0; i < NP; ++i) {{
        th1[i] = x[i];
        th2[i] = x[NP + i] / k_p;
    }}
    th3 = x[2 * NP] / k_p;
    *c0 = K_M / k_p; /* (E.5) */
    for (j = 0; j < NB; ++j) {{ /* w_x = theta_1' C_1 + theta_2' C_2 */
        acc = th1[0] * C1[0][j];
        for (i = 1; i < NP; ++i) acc += th1[i] * C1[i][j];
        t = th2[0] * C2[0][j];
        for (i = 1; i < NP; ++i) t += th2[i] * C2[i][j];
        w_x[j] = acc + t;
    }}
    acc = th1[0] * D1[0][1];
    t = th2[0] * D2[0][1];
    for (i = 1; i < NP; ++i) {{
        acc += th1[i] * D1[i][1];
        t += th2[i] * D2[i][1];
    }}
    *w_y = acc + t + th3;
    acc = th1[0] * D1[0][0];
    t = th2[0] * D2[0][0];
    for (i = 1; i < NP; ++i) {{
        acc += th1[i] * D1[i][0];
        t += th2[i] * D2[i][0];
    }}
    *den = ONE - acc - t; /* the algebraic loop through alpha/Lambda's direct term */
    for (j = 0; j < NB; ++j) {{
        if (!FINITE_(w_x[j])) return "non-finite control-law parameters from (E.6)";
    }}
    if (!(FINITE_(*w_y) && FINITE_(*c0) && FINITE_(*den))) {{
        return "non-finite control-law parameters from (E.6)";
    }}
    if ({math_f['fabs']}(*den) < (({real})1e-6)) {{
        return "ill-posed algebraic loop of the discrete law";
    }}
    return 0;
}}

static void load_initial_gains_({name}_state *s)
{{
    int j;
    for (j = 0; j < NB; ++j) s->w_x[j] = W_X0[j];
    s->w_y = W_Y0;
    s->c0 = C00;
    s->den = DEN0;
    for (j = 0; j < 3; ++j) s->theta_used[j] = THETA0[j];
}}

/* _stiffness: lambda_max(Gamma R) T_s; Gamma R is similar to the symmetric G R G, G = Gamma^(1/2) */
static {real} stiffness_(const {name}_state *s)
{{
    {real} m[3][3], g[3], q, p1, p2, pp, b[3][3], r, phi, e1, e2, e3, big;
    int i, j;
    for (i = 0; i < 9; ++i) {{
        if (!FINITE_(s->st[3 + i])) return ({real}){_lit(math.inf, precision)};
    }}
    for (i = 0; i < 3; ++i) g[i] = {math_f['sqrt']}(s->gamma[i]);
    for (i = 0; i < 3; ++i) {{
        for (j = 0; j < 3; ++j) m[i][j] = g[i] * s->st[3 + 3 * i + j] * g[j];
    }}
    p1 = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2];
    if (p1 == ZERO) {{
        e1 = {math_f['fabs']}(m[0][0]);
        e2 = {math_f['fabs']}(m[1][1]);
        e3 = {math_f['fabs']}(m[2][2]);
    }} else {{ /* the trigonometric solution of the characteristic cubic (Smith 1961) */
        q = (m[0][0] + m[1][1] + m[2][2]) / (({real})3.0);
        p2 = (m[0][0] - q) * (m[0][0] - q) + (m[1][1] - q) * (m[1][1] - q) + (m[2][2] - q) * (m[2][2] - q)
             + (({real})2.0) * p1;
        pp = {math_f['sqrt']}(p2 / (({real})6.0));
        for (i = 0; i < 3; ++i) {{
            for (j = 0; j < 3; ++j) b[i][j] = (m[i][j] - (i == j ? q : ZERO)) / pp;
        }}
        r = (b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1]) - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
             + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0])) / (({real})2.0);
        if (r <= -ONE) {{
            phi = (({real}){lit(math.pi / 3)});
        }} else if (r >= ONE) {{
            phi = ZERO;
        }} else {{
            phi = {math_f['acos']}(r) / (({real})3.0);
        }}
        e1 = q + (({real})2.0) * pp * {math_f['cos']}(phi);
        e3 = q + (({real})2.0) * pp * {math_f['cos']}(phi + (({real}){lit(2 * math.pi / 3)}));
        e2 = (({real})3.0) * q - e1 - e3;
        e1 = {math_f['fabs']}(e1);
        e2 = {math_f['fabs']}(e2);
        e3 = {math_f['fabs']}(e3);
    }}
    big = e1 > e2 ? e1 : e2;
    big = big > e3 ? big : e3;
    return big / FS;
}}

/* _update_law: the checks, then theta_p -> theta_c */
static void update_law_({name}_state *s)
{{
    const char *why;
    {real} w_x[NB], w_y, c0, den, trace, stiff, change, dt, scale, rel;
    int i, rejected_now, projected_now;
    if (!s->p.adaptive) {{
        return;
    }}
    rejected_now = s->est_rejected > s->last_rejected;
    projected_now = s->est_projected > s->last_projected;
    if (s->est_projected > s->last_projected) s->projected_samples += s->est_projected - s->last_projected;
    if (s->est_rejected > s->last_rejected) s->rejected_samples += s->est_rejected - s->last_rejected;
    s->last_projected = s->est_projected;
    s->last_rejected = s->est_rejected;
    trace = ZERO; /* normalised trace of R: phi phi'/m^2 has one < 1 (D.6), so R's stays below 1/kappa_f */
    for (i = 0; i < 3; ++i) trace += s->weight[i] * s->st[3 + 4 * i] * s->weight[i];
    stiff = stiffness_(s);
    dt = (({real})(s->k - s->k_mapped > 1 ? s->k - s->k_mapped : 1)) / FS;
    change = ZERO;
    for (i = 0; i < 3; ++i) {{ /* _relative_rate */
        scale = {math_f['fabs']}(s->theta_used[i]);
        if (!(scale > TINY)) scale = TINY; /* np.maximum(|ref|, 1e-300) */
        rel = {math_f['fabs']}(s->st[i] - s->theta_used[i]) / scale;
        if (rel > change || rel != rel) change = rel;
    }}
    change = change / dt;
    if (!FINITE_(trace) || trace > (({real})10.0) / s->p.forgetting_factor) {{
        estimator_reset_(s, s->theta_used);
        s->last_projected = s->last_rejected = 0;
        ++s->rejected_updates;
        flag_(s, 2, "adaptive law blew up (normalised trace of R): restarted from the parameters in use");
    }} else if (stiff > (({real}){lit(STABILITY_MARGIN * RK4_STABILITY_LIMIT)})) {{
        estimator_reset_(s, s->theta_used);
        s->last_projected = s->last_rejected = 0;
        ++s->rejected_updates;
        flag_(s, 2, "adaptive law at its numerical stability limit (lambda_max(Gamma R) T_s, sec. 6.4.2): "
                    "restarted from the parameters in use; reduce Gamma or raise alpha0");
    }} else if (change > s->max_rate) {{
        estimator_reset_(s, s->theta_used);
        s->last_projected = s->last_rejected = 0;
        ++s->rejected_updates;
        flag_(s, 2, "estimates diverging (relative change > max_estimate_rate): adaptive law restarted from "
                    "the parameters in use, control law keeps its last good parameters");
    }} else if (rejected_now) {{
        ++s->rejected_updates;
        flag_(s, 2, "adaptive law numerically unstable; control law keeps its last good parameters");
    }} else if (projected_now) {{
        ++s->rejected_updates;
        flag_(s, 1, "estimate projected to its bounds; control law keeps its last good parameters");
    }} else {{
        why = map_(s->st, w_x, &w_y, &c0, &den);
        if (why) {{
            ++s->rejected_updates;
            flag_(s, 2, why);
        }} else {{
            for (i = 0; i < NB; ++i) s->w_x[i] = w_x[i];
            s->w_y = w_y;
            s->c0 = c0;
            s->den = den;
            for (i = 0; i < 3; ++i) s->theta_used[i] = s->st[i];
            ++s->updates;
            s->k_mapped = s->k;
        }}
    }}
}}

const char *{name}_check_params(const {name}_params *p)
{{
    static const char *const bad_bounds[3] = {{"bounds for b0: need lower < upper (5.1)",
                                              "bounds for a1: need lower < upper (5.1)",
                                              "bounds for a0: need lower < upper (5.1)"}};
    int i;
{chr(10).join(ranges)}
    for (i = 0; i < 3; ++i) {{ /* MracSettings.mrac_params: the box, theta0 inside it */
        if (p->bounds_lower[i] != p->bounds_lower[i] || p->bounds_upper[i] != p->bounds_upper[i]
            || !(p->bounds_lower[i] < p->bounds_upper[i])) {{
            return bad_bounds[i];
        }}
    }}
    for (i = 0; i < 3; ++i) {{
        if (!(p->bounds_lower[i] <= THETA0[i] && THETA0[i] <= p->bounds_upper[i])) {{
            return "theta0 lies outside the bounds of the projection (D.5)";
        }}
    }}
    if (!(FINITE_(p->forgetting_factor) && p->forgetting_factor > ZERO)) {{ /* MracParams.validated */
        return "forgetting_factor must be finite and > 0 (D.5)";
    }}
    if (!(FINITE_(p->alpha0) && p->alpha0 > ZERO)) {{
        return "alpha0 must be finite and > 0 (D.6)";
    }}
    if (!(FINITE_(p->command_limit_v) && p->command_limit_v > ZERO)) {{
        return "command_limit_v must be finite and > 0 (E.1)";
    }}
    for (i = 0; i < 3; ++i) {{
        if (!(FINITE_(p->adaptive_gain_thesis[i]) && p->adaptive_gain_thesis[i] > ZERO)) {{
            return "adaptive_gain_thesis must be 3 values > 0 (Gamma > 0, D.5)";
        }}
    }}
    if (p->adaptive != 0 && p->adaptive != 1) {{
        return "adaptive must be true (1) or false (0)";
    }}
    return 0;
}}

void {name}_reset({name}_state *s)
{{
    int i;
    for (i = 0; i < NB; ++i) s->x[i] = ZERO;
    for (i = 0; i < NU; ++i) s->xu[i] = ZERO;
    for (i = 0; i < NY; ++i) s->xy[i] = ZERO;
    s->u_last = ZERO;
    s->k = 0;
    s->k_mapped = 0;
    estimator_reset_(s, THETA0);
    load_initial_gains_(s);
    s->last_projected = s->last_rejected = 0;
    s->updates = s->rejected_updates = s->projected_samples = s->rejected_samples = 0;
    s->level = {macro}_OK;
    s->reason = "";
}}

void {name}_init({name}_state *s)
{{
    s->p = {name}_exported_params;
    derive_(s);
    {name}_reset(s);
}}

const char *{name}_set_params({name}_state *s, const {name}_params *p)
{{
    const char *reason = {name}_check_params(p);
    const int was_adaptive = s->p.adaptive;
    if (reason) {{
        return reason;
    }}
    s->p = *p; /* MracParams.set_params in place: every state kept */
    derive_(s);
    if (was_adaptive && !p->adaptive) {{
        load_initial_gains_(s); /* the fixed-parameter law at theta0 */
    }}
    return 0;
}}

/* _recover: back to the nominal law at theta0, bank restarted holding the command */
static void recover_({name}_state *s)
{{
    int i;
    load_initial_gains_(s);
    for (i = 0; i < NB; ++i) s->x[i] = ZERO;
    s->x[NB - 1] = s->u_last / CU[NB - 1];
    for (i = 0; i < NU; ++i) s->xu[i] = ZERO;
    for (i = 0; i < NY; ++i) s->xy[i] = ZERO;
    estimator_reset_(s, THETA0);
    flag_(s, 2, "control signal diverged: command held, law and adaptive law restarted from theta0");
}}

{real} {name}_step({name}_state *s, {real} r, {real} y)
{{
    {real} v, u, acc, xn[NB];
    int i, j;
    if (!(FINITE_(r) && FINITE_(y))) {{
        flag_(s, 2, "non-finite input: command held");
        return s->u_last;
    }}
    acc = s->w_x[0] * s->x[0];
    for (j = 1; j < NB; ++j) acc += s->w_x[j] * s->x[j];
    v = (acc + s->w_y * y + s->c0 * r) / s->den; /* (E.1) */
    acc = CU[0] * s->x[0];
    for (j = 1; j < NB; ++j) acc += CU[j] * s->x[j];
    u = acc + DU * v; /* u = (1/s) v, sec. 6.4.1 */
    if (!(FINITE_(v) && FINITE_(u) && {math_f['fabs']}(u) <= s->p.command_limit_v)) {{
        recover_(s);
        return s->u_last;
    }}
    for (i = 0; i < NB; ++i) {{
        acc = AD[i][0] * s->x[0];
        for (j = 1; j < NB; ++j) acc += AD[i][j] * s->x[j];
        xn[i] = acc + BD[i][0] * v + BD[i][1] * y;
    }}
    for (i = 0; i < NB; ++i) s->x[i] = xn[i];
    s->u_last = u;
    if (s->p.adaptive) {{
        adapt_(s, u, y);
    }}
    ++s->k;
    if (s->p.controller_update_samples && s->k % s->p.controller_update_samples == 0) {{
        update_law_(s);
    }}
    return u;
}}

int {name}_update_controller({name}_state *s, const char **reason)
{{
    int level;
    update_law_(s);
    level = s->level;
    if (reason) *reason = s->reason;
    s->level = {macro}_OK;
    s->reason = "";
    return level;
}}
"""
    main = example_main(name, real, precision, ["r", "y"],
                        f"A real-time loop calls {name}_step from its sample ISR or RT thread instead "
                        "(docs/export.md).", libm=True)
    return {f"{name}.h": header, f"{name}.c": source, "main.c": main}
