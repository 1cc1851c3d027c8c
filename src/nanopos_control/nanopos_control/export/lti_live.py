"""C99 code of an LTI law with live parameters: `<name>_set_params` rebuilds the law's continuous
state space from the new parameters (the formulas of its `controller_lti()`), discretises it as the
Python kernel does, and keeps the state, as `ParametrisedLaw.set_params` does (issue 25 item 3).

The discretisation is scipy's `cont2discrete(method="bilinear")`, which python-control's `c2d` calls
for the Python kernel (alpha = 1/2, T = 1/fs):

    M = I − (T/2) A,   A_d = M⁻¹ (I + (T/2) A),   B_d = M⁻¹ (T B),   C_d = (M⁻ᵀ Cᵀ)ᵀ,   D_d = D + ½ C B_d

each solve by an LU factorisation with partial pivoting (LAPACK's dgesv does the same; its blocked
order differs in the last bits, so an accepted change gives the Python u to rounding, not bit for bit).
`init` loads the matrices the Python kernel computed (written with `repr`), so until the first
`set_params` the module is the baked export's law exactly.

Validation is the node's: the parameter descriptor's range (the controller node's `docs`: the same
bounds, copied here, and a test compares them with the node's), then the law's `validated()` and its
sample-rate check, with the same messages without the value. A refused set returns the reason and
changes nothing. A parameter that sets the state order (PI's `filter_order`, `reference_filter`) is
fixed in the export: a set that changes it is refused (export again).

No library call at all: finiteness is tested as x − x == 0 (false for ±inf and NaN).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_control.export.lti_c import (
    PRECISIONS,
    ascii_text,
    c_identifier,
    example_main,
    header_comment,
)
from nanopos_control.export.schemes import ExportInfo


@dataclass(frozen=True)
class LiveField:
    """A live-tunable real parameter, with the node descriptor's range [minimum, maximum] and unit."""

    name: str
    unit: str
    minimum: float
    maximum: float


@dataclass(frozen=True)
class LiveSpec:
    """How the C module of one LTI law rebuilds its continuous (A, B, C, D) from parameters `p`."""

    fields: tuple[LiveField, ...]
    # (condition that must hold, reason otherwise): validated() and the sample-rate check, in order
    rules: tuple[tuple[str, str], ...]
    # C statements filling ac[i][j], bc[i][j], cc[j], dc[j] (zeroed before) from p->field, TWO_PI, FS
    build: tuple[str, ...]
    fixed: tuple[tuple[str, str], ...] = ()  # (field, C type) of parameters fixed in the export ("real": the real)
    after: tuple[str, ...] = ()  # C statements on the accepted change (old: the previous params, s)
    helpers: str = ""  # C code at file scope the build calls ({real}: the real type)
    fixed_reason: str = "it sets the state order"  # why the fixed fields cannot change in C


def _positive(name: str, unit: str, maximum: float) -> LiveField:
    return LiveField(name, unit, 0.0, maximum)


def _require_positive(name: str, equation: str) -> tuple[str, str]:
    """require_positive() of laws/integral.py."""
    return (f"p->{name} > ZERO", f"{name} must be a finite number > 0 ({equation})")


_INTEGRATOR = ("ac[0][0] = ZERO;", "bc[0][0] = p->integral_gain;", "bc[0][1] = -p->integral_gain;",
               "cc[0] = ONE;")  # integrator_lti(k_i): u = k_i/s (r - y), state = u


def live_spec(scheme: str, law: Any) -> LiveSpec | None:
    """The live form of `scheme`'s law (None: its parameters stay baked in, e.g. MRC's synthesis).

    The ranges are the controller nodes' descriptors (nodes/<scheme>_controller_node.py `docs`)."""
    if scheme == "integral":
        return LiveSpec((_positive("integral_gain", "V/(m s)", 1e15),),
                        (_require_positive("integral_gain", "k_i > 0, §3.4.1"),), _INTEGRATOR)
    if scheme == "di":
        nyquist = law.sample_rate_hz / 2
        return LiveSpec((_positive("integral_gain", "V/(m s)", 1e15), _positive("filter_cutoff_hz", "Hz", 1e6)),
                        (_require_positive("integral_gain", "k_i > 0, (3.44)"),
                         _require_positive("filter_cutoff_hz", "ω_c > 0, (3.45)"),
                         ("p->filter_cutoff_hz < FS / (({real})2.0)",
                          f"filter_cutoff_hz must be below the Nyquist frequency {nyquist:g} Hz (§3.4.6, "
                          "the filters are also the anti-aliasing filters)")),
                        _INTEGRATOR)
    if scheme == "psd":
        return LiveSpec((_positive("integral_gain", "V/(m s)", 1e15), _positive("shunt_inductance_h", "H", 100.0),
                         _positive("shunt_resistance_ohm", "Ohm", 1e9)),
                        (_require_positive("integral_gain", "k_i > 0, (3.37)"),
                         _require_positive("shunt_inductance_h", "L > 0, (3.36)"),
                         _require_positive("shunt_resistance_ohm", "R > 0, (3.36)")),
                        _INTEGRATOR)
    if scheme == "ppf":
        return LiveSpec((_positive("damping_gain", "V/(m s^2)", 1e20), _positive("damping_ratio", "-", 10.0),
                         _positive("damping_frequency_hz", "Hz", 1e6), _positive("tracking_gain", "1/s", 1e9)),
                        (_require_positive("damping_gain", "k_d > 0, (3.18)"),
                         _require_positive("damping_ratio", "ζ_d > 0, (3.18)"),
                         _require_positive("damping_frequency_hz", "ω_d > 0, (3.18)"),
                         _require_positive("tracking_gain", "k_t > 0, (3.19)")),
                        ("w = TWO_PI * p->damping_frequency_hz;",  # PositivePositionFeedbackParams.damping_frequency
                         "ac[1][2] = w;", "ac[2][0] = w;", "ac[2][1] = -w;",
                         "ac[2][2] = (({real})-2.0) * p->damping_ratio * w;",  # -2.0 * z_d * w_d, (3.18)
                         "bc[0][0] = -p->tracking_gain;", "bc[0][1] = p->tracking_gain;",  # (3.19)
                         "bc[2][1] = -w;", "cc[1] = -p->damping_gain / (w * w);"))  # -k_d / w_d**2
    if scheme == "irc":
        return LiveSpec((_positive("damping_gain", "V/(m s)", 1e15), _positive("feedthrough", "m/V", 1e-3),
                         _positive("tracking_gain", "1/s", 1e9)),
                        (_require_positive("damping_gain", "k_d > 0, (3.23)"),
                         _require_positive("feedthrough", "D_f > 0, (3.23)"),
                         _require_positive("tracking_gain", "k_t > 0, (3.24)")),
                        ("ac[1][0] = ONE;", "ac[1][1] = -p->damping_gain * p->feedthrough;",  # (3.23)
                         "bc[0][0] = -p->tracking_gain;", "bc[0][1] = p->tracking_gain;", "bc[1][1] = -ONE;",
                         "cc[1] = -p->damping_gain;"))
    if scheme == "iff":
        return LiveSpec((_positive("integral_gain", "V/(m s)", 1e15), _positive("force_scale", "m/V", 1e6),
                         _positive("split_frequency_hz", "Hz", 1e5)),
                        (_require_positive("integral_gain", "k_i > 0, (3.27)"),
                         _require_positive("force_scale", "λ > 0, (3.30)"),
                         _require_positive("split_frequency_hz", "ω_f > 0, (3.28)")),
                        ("w = TWO_PI * p->split_frequency_hz;",  # IntegralForceFeedbackParams.split_frequency
                         "ac[0][1] = -ONE;", "ac[0][2] = -ONE;", "ac[1][1] = -w;", "ac[2][2] = -w;",
                         "bc[0][0] = p->integral_gain;", "bc[0][2] = p->integral_gain * p->force_scale;",
                         "bc[1][1] = w * p->integral_gain;", "bc[2][2] = w * p->integral_gain * p->force_scale;",
                         "cc[0] = ONE;"))
    if scheme == "feedforward":
        return LiveSpec((_positive("linear_gain", "m/V", 1e3),),
                        (("p->linear_gain > ZERO", "linear_gain must be finite and > 0 m/V (2.9)"),),
                        ("dc[0] = ONE / p->linear_gain;",))
    if scheme == "pi":
        return _pi_spec(law)
    if scheme == "mrc":
        return _mrc_spec(law)
    return None


def _mrc_spec(law: Any) -> LiveSpec:
    """MRC (§3.4.7): the nominal plant (b_0, a_1, a_0) is live — the map (E.5)–(E.6) is affine in (a_1, a_0)
    for fixed cut-offs (ModelReferenceMap: one 13×13 solve), then the observer canonical realisation of
    ModelReferenceDesign.controller_state_space(); the three cut-offs are fixed (they set S's pieces)."""
    from nanopos_control.laws.model_reference import ModelReferenceMap

    p = law.params
    two_pi = 2.0 * np.pi  # ModelReferenceControl._synthesize
    mapping = ModelReferenceMap(two_pi * p.filter_cutoff_hz, two_pi * p.reference_model_cutoff_hz,
                                two_pi * p.observer_cutoff_hz)
    w = mapping.frequency_scale
    lam = np.asarray(mapping.lambda_poly, dtype=float)
    n_s = mapping.sylvester_terms[0][0].shape[0]
    n = lam.size - 1  # 6: θ_1, θ_2 have n entries, the law has n + 1 states
    fields = (_positive("plant_gain", "m/(s^2 V)", 1e12), _positive("plant_damping", "1/s", 1e7),
              _positive("plant_stiffness", "1/s^2", 1e14))
    rules = (("p->plant_gain > ZERO", "plant_gain must be finite and > 0 (6.1): b_0 > 0 (k_p sign known, E.1)"),
             ("p->plant_stiffness > ZERO", "plant_stiffness must be finite and > 0 (6.1): a_0 > 0"))
    fixed = (("filter_cutoff_hz", "real"), ("reference_model_cutoff_hz", "real"), ("observer_cutoff_hz", "real"))

    def arr(m: NDArray[np.float64]) -> str:
        m = np.asarray(m, dtype=float)
        if m.ndim == 1:
            return "{" + ", ".join(_lit(v) for v in m) + "}"
        return "{\n    " + ",\n    ".join(arr(row) for row in m) + "\n}"

    helpers = f"""
/* ModelReferenceMap (E.5)-(E.6) for the exported cut-offs: S = S0 + (a_1/w) S1 + (a_0/w^2) S2, p likewise */
static const {{real}} MS0[{n_s}][{n_s}] = {arr(mapping.sylvester_terms[0][0])};
static const {{real}} MS1[{n_s}][{n_s}] = {arr(mapping.sylvester_terms[0][1])};
static const {{real}} MS2[{n_s}][{n_s}] = {arr(mapping.sylvester_terms[0][2])};
static const {{real}} MP0[{n_s}] = {arr(mapping.sylvester_terms[1][0])};
static const {{real}} MP1[{n_s}] = {arr(mapping.sylvester_terms[1][1])};
static const {{real}} MP2[{n_s}] = {arr(mapping.sylvester_terms[1][2])};
static const {{real}} LAMBDA_[{n + 1}] = {arr(lam)}; /* Lambda of (E.3) in s' */

/* ModelReferenceDesign.controller_state_space() of the map's theta_c: 0 if (E.6) fails */
static int mrc_design_(const {{real}} b0, const {{real}} a1, const {{real}} a0, {{real}} ac[{n + 1}][{n + 1}],
                       {{real}} bc[{n + 1}][2])
{{
    {{real}} a[{n_s}][{n_s}], x[{n_s}], k_p, a1s, a0s, c0, th3, big, mag, t, den[{n + 2}], n_y[{n + 1}];
    int i, j, k, best;
    k_p = b0 * (({{real}}){_lit((mapping.filter_cutoff / w) ** 4)}) / (({{real}}){_lit(w ** 3)});
    if (!(FINITE_(k_p) && k_p != ZERO)) return 0;
    a1s = a1 / (({{real}}){_lit(w)});
    a0s = a0 / (({{real}}){_lit(w ** 2)});
    for (i = 0; i < {n_s}; ++i) {{
        for (j = 0; j < {n_s}; ++j) a[i][j] = MS0[i][j] + a1s * MS1[i][j] + a0s * MS2[i][j];
        x[i] = MP0[i] + a1s * MP1[i] + a0s * MP2[i];
    }}
    for (k = 0; k < {n_s}; ++k) {{ /* LU with partial pivoting (np.linalg.solve) */
        best = k;
        big = a[k][k] < ZERO ? -a[k][k] : a[k][k];
        for (i = k + 1; i < {n_s}; ++i) {{
            mag = a[i][k] < ZERO ? -a[i][k] : a[i][k];
            if (mag > big) {{
                big = mag;
                best = i;
            }}
        }}
        if (big == ZERO || !FINITE_(big)) return 0;
        if (best != k) {{
            for (j = 0; j < {n_s}; ++j) {{
                t = a[k][j];
                a[k][j] = a[best][j];
                a[best][j] = t;
            }}
            t = x[k];
            x[k] = x[best];
            x[best] = t;
        }}
        for (i = k + 1; i < {n_s}; ++i) {{
            a[i][k] /= a[k][k];
            for (j = k + 1; j < {n_s}; ++j) a[i][j] -= a[i][k] * a[k][j];
            x[i] -= a[i][k] * x[k];
        }}
    }}
    for (i = {n_s} - 1; i >= 0; --i) {{
        for (j = i + 1; j < {n_s}; ++j) x[i] -= a[i][j] * x[j];
        x[i] /= a[i][i];
    }}
    for (i = 0; i < {n_s}; ++i) if (!FINITE_(x[i])) return 0;
    th3 = x[{2 * n}] / k_p;
    c0 = (({{real}}){_lit(mapping.k_m)}) / k_p; /* (E.5) */
    /* controller_polynomials: D = s'(Lambda - theta_1' alpha), N_r = c_0 Lambda,
       N_y = theta_2' alpha + theta_3 Lambda */
    den[0] = LAMBDA_[0];
    n_y[0] = th3 * LAMBDA_[0] + ZERO;
    for (i = 1; i <= {n}; ++i) {{
        den[i] = LAMBDA_[i] - x[i - 1];
        n_y[i] = th3 * LAMBDA_[i] + x[{n} + i - 1] / k_p;
    }}
    den[{n + 1}] = ZERO;
    for (i = 0; i <= {n}; ++i) {{ /* observer canonical form, A = w A~, B = B~ */
        ac[i][0] = (({{real}}){_lit(w)}) * -den[i + 1];
        if (i < {n}) ac[i][i + 1] = (({{real}}){_lit(w)});
        bc[i][0] = c0 * LAMBDA_[i];
        bc[i][1] = n_y[i];
    }}
    return 1;
}}
"""
    build = ("if (!mrc_design_(p->plant_gain, p->plant_damping, p->plant_stiffness, ac, bc)) {",
             "    return \"plant gives no model reference law ((E.6) singular or non-finite)\";",
             "}",
             "cc[0] = ONE;")
    return LiveSpec(fields, rules, build, fixed, (), helpers, "it sets the pieces of the synthesis (E.6)")


def _pi_spec(law: Any) -> LiveSpec:
    from scipy import signal

    p = law.params
    nyquist = law.sample_rate_hz / 2
    fields = (LiveField("proportional_gain", "V/m", 0.0, 1e12), _positive("integral_gain", "V/(m s)", 1e15),
              _positive("filter_cutoff_hz", "Hz", 1e6))
    rules = (("p->proportional_gain >= ZERO", "proportional_gain must be finite and >= 0 V/m (4.15)"),
             ("p->integral_gain > ZERO", "integral_gain must be finite and > 0 V/(m s) (4.15)"),
             ("p->filter_cutoff_hz > ZERO", "filter_cutoff_hz must be finite and > 0 Hz (4.16)"),
             ("p->filter_cutoff_hz <= FS / (({real})2.0)",
              f"filter_cutoff_hz must not exceed the Nyquist frequency {nyquist:g} Hz (the filters (4.16) are "
              "the anti-aliasing filters)"))
    fixed = (("filter_order", "int"), ("reference_filter", "int"))
    if not p.reference_filter:  # ss([[0]], [[ki, -ki]], [[1]], [[kp, -kp]])
        build: tuple[str, ...] = ("bc[0][0] = p->integral_gain;", "bc[0][1] = -p->integral_gain;", "cc[0] = ONE;",
                                  "dc[0] = p->proportional_gain;", "dc[1] = -p->proportional_gain;")
        return LiveSpec(fields, rules, build, fixed)
    # reference_prefilter(): the unit Butterworth (scipy butter + tf2ss, fixed by filter_order) scaled by ω_c
    b, a = signal.butter(int(p.filter_order), 1.0, btype="low", analog=True)
    an, bn, cn, _ = (np.asarray(m, dtype=float) for m in signal.tf2ss(b, a))
    n = an.shape[0]
    lines = ["w = TWO_PI * p->filter_cutoff_hz;"]
    lines += [f"ac[{i}][{j}] = w * (({{real}}){_lit(an[i, j])});" for i in range(n) for j in range(n)
              if an[i, j] != 0.0]
    lines += [f"bc[{i}][0] = w * (({{real}}){_lit(bn[i, 0])});" for i in range(n) if bn[i, 0] != 0.0]
    lines += [f"ac[{n}][{j}] = (({{real}}){_lit(cn[0, j])});" for j in range(n) if cn[0, j] != 0.0]  # d/dt ∫e
    lines += [f"bc[{n}][1] = -ONE;"]
    lines += [f"cc[{j}] = p->proportional_gain * (({{real}}){_lit(cn[0, j])});" for j in range(n) if cn[0, j] != 0.0]
    lines += [f"cc[{n}] = p->integral_gain;", "dc[1] = -p->proportional_gain;"]
    # ProportionalIntegral.set_params: k_i ∫e carries over a gain change
    after = (f"s->x[{n}] *= old.integral_gain / p->integral_gain;",)
    return LiveSpec(fields, rules, tuple(lines), fixed, after)


def _lit(value: float) -> str:
    return repr(float(value))


def _literal(value: float, precision: str) -> str:
    if not math.isfinite(value):
        raise ValueError(f"a discrete matrix entry is {value}: the law cannot be exported")
    if precision == "double":
        return repr(float(value))
    return f"{float(np.float32(value)):.9e}f"


def _matrix(m: NDArray[np.float64], precision: str) -> str:
    rows = ["{" + ", ".join(_literal(v, precision) for v in row) + "}" for row in m]
    return "{" + ", ".join(rows) + "}"


def _terms(matrix: str, names: Sequence[str]) -> str:
    return " + ".join(f"{matrix}[{j}] * {n}" for j, n in enumerate(names)) if names else "ZERO"


def export_live_lti_c(law: Any, info: ExportInfo, spec: LiveSpec, precision: str = "double",
                      name: str | None = None) -> dict[str, str]:
    """{file name: text} of `<name>.h`, `<name>.c` and `main.c` for an LTI law with `set_params`."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    name = c_identifier(name or f"nanopos_{info.scheme}")
    macro = name.upper()
    real = f"{name}_real"
    a, b, c, d = (np.asarray(m, dtype=float) for m in law.discrete_matrices())
    n, m = a.shape[0], b.shape[1]
    nn, mm = max(n, 1), m
    channels = tuple(law.measurement_channels)
    y_args = ["y"] if len(channels) == 1 else [f"y_{c_identifier(ch)}" for ch in channels]
    inputs = ["r", *y_args]
    assert len(inputs) == m
    signature = f"{real} {name}_step({name}_state *s, {real} r" + "".join(f", {real} {y}" for y in y_args) + ")"
    params = dataclasses.asdict(law.params)
    live = [f.name for f in spec.fields]
    comment = header_comment(law, info, precision, name)
    # the baked export's closing words on set_params do not hold here
    comment = comment.replace(" * There is no set_params: an LTI law's parameters are inside its discrete matrices;\n"
                              " * to change one, export again (nanopos export ... --params FILE).\n",
                              ascii_text_block([
                                  f"Live-tunable through {name}_set_params: {', '.join(live)} (the node's range",
                                  "and validation; a refusal keeps the old values). The new continuous law is",
                                  "discretised in C as python-control's c2d (Tustin, LU solves); the state is kept.",
                                  *([f"Fixed in this export ({spec.fixed_reason.replace('it sets', 'they set')}): "
                                     f"{', '.join(f for f, _ in spec.fixed)}; export again to change them."]
                                    if spec.fixed else []),
                              ]))
    comment = comment.replace("BAKED IN at export time:", "as exported:")
    comment = comment.replace(" * No dynamic memory, no library calls.", " * No dynamic memory, no library calls "
                              "(not even math.h).")
    members = [f"    {real} {f.name};" for f in spec.fields] + [f"    {real if t == 'real' else t} {f};"
                                                                for f, t in spec.fixed]
    header = comment + f"""#ifndef {macro}_H
#define {macro}_H

typedef {precision} {real};

#define {macro}_ORDER {n}
#define {macro}_SAMPLE_RATE_HZ {info.sample_rate_hz!r}
#define {macro}_N_MEASUREMENTS {len(channels)}

/* The law's parameters (the params dataclass' fields, SI). */
typedef struct {{
{chr(10).join(members)}
}} {name}_params;

/* The law: its parameters, its discrete matrices and its state x_k (plain data, may be static). */
typedef struct {{
    {name}_params p;
    {real} ad[{nn}][{nn}], bd[{nn}][{mm}], cd[{nn}], dd[{mm}];
    {real} x[{nn}];
}} {name}_state;

/* The parameters this module was exported with. */
extern const {name}_params {name}_exported_params;

/* Load {name}_exported_params (with the Python kernel's discrete matrices) and put the law at rest. */
void {name}_init({name}_state *s);
/* Back to rest (x = 0), parameters kept. */
void {name}_reset({name}_state *s);
/* NULL if p is valid for this module, else the reason (the node's range, then the law's validation). */
const char *{name}_check_params(const {name}_params *p);
/* Apply p now (between two steps): NULL on success (the state is kept); else the reason, nothing changed. */
const char *{name}_set_params({name}_state *s, const {name}_params *p);
/* One sample: u_k from r_k and the measurement(s), then the state update. */
{signature};

#endif /* {macro}_H */
"""
    zero = "0.0" if precision == "double" else "0.0f"
    if n:
        decls = (f"    {real} ac[{n}][{n}], bc[{n}][{m}], cc[{n}], dc[{m}];\n"
                 f"    {real} ad[{n}][{n}], bd[{n}][{m}], cd[{n}], dd[{m}];\n"
                 f"    {name}_params old;\n    int i, j;\n")
        zeroing = (f"    for (i = 0; i < {n}; ++i) {{ /* the continuous law of controller_lti() */\n"
                   f"        for (j = 0; j < {n}; ++j) ac[i][j] = ZERO;\n"
                   f"        for (j = 0; j < {m}; ++j) bc[i][j] = ZERO;\n"
                   "        cc[i] = ZERO;\n    }\n"
                   f"    for (j = 0; j < {m}; ++j) dc[j] = ZERO;")
    else:  # a static gain: D only
        decls = f"    {real} dc[{m}], dd[{m}];\n    {name}_params old;\n    int j;\n"
        zeroing = f"    for (j = 0; j < {m}; ++j) dc[j] = ZERO; /* the continuous law of controller_lti() */"
    lit = lambda v: _literal(v, precision)  # noqa: E731
    exported = ",\n".join([f"    {lit(float(params[f]))} /* {f} */" for f in live]
                          + [f"    {lit(float(params[f])) if t == 'real' else int(params[f])} /* {f} */"
                             for f, t in spec.fixed])
    checks = check_lines(spec, real, precision, f"{name}_exported_params")
    build = "\n".join(f"    {line.replace('{real}', real)}" for line in spec.build)
    uses_w = any(line.startswith("w = ") for line in spec.build)
    after = "\n".join(f"    {line}" for line in spec.after)
    xs = [f"x{i}" for i in range(n)]
    step = [f"    const {real} {x} = s->x[{i}];" for i, x in enumerate(xs)]
    # u = (C x) + (D v), then x' = (A x) + (B v): LinearControlLaw.step's order
    step.append(f"    const {real} u = ({_terms('s->cd', xs)}) + ({_terms('s->dd', inputs)});")
    step += [f"    s->x[{i}] = ({_terms(f's->ad[{i}]', xs)}) + ({_terms(f's->bd[{i}]', inputs)});" for i in range(n)]
    if n == 0:
        step.append("    (void)s->x;")
    step.append("    return u;")
    tustin = tustin_c(n, m, real) if n else ""
    helpers = spec.helpers.replace("{real}", real)
    discretise_call = ("    if (!tustin_(ac, bc, cc, dc, ad, bd, cd, dd)) {\n"
                       "        return \"the discretisation failed (I - (T/2) A singular or a non-finite entry)\";\n"
                       "    }") if n else ("    dd[0] = dc[0];\n    if (!FINITE_(dd[0])) {\n"
                                          "        return \"the discretisation failed (a non-finite entry)\";\n    }")
    copy = [f"    for (i = 0; i < {n}; ++i) {{",
            f"        for (j = 0; j < {n}; ++j) s->ad[i][j] = ad[i][j];",
            f"        for (j = 0; j < {m}; ++j) s->bd[i][j] = bd[i][j];",
            "        s->cd[i] = cd[i];",
            "    }"] if n else []
    copy.append(f"    for (j = 0; j < {m}; ++j) s->dd[j] = dd[j];")
    ad0 = _matrix(a, precision) if n else f"{{{{{lit(0.0)}}}}}"
    bd0 = _matrix(b, precision) if n else "{{" + ", ".join([lit(0.0)] * m) + "}}"
    cd0 = ("{" + ", ".join(lit(v) for v in c[0]) + "}") if n else f"{{{lit(0.0)}}}"
    dd0 = "{" + ", ".join(lit(v) for v in d[0]) + "}"
    source = f"""/* {name}.c - see {name}.h. Generated: mirrors LinearControlLaw.step and ParametrisedLaw.set_params
 * (laws/base.py, laws/integral.py). */
#include "{name}.h"

#define ZERO (({real}){zero})
#define ONE (({real})1.0)
#define HALF (({real})0.5)
#define TWO_PI (({real}){lit(2.0 * math.pi)})
#define FS (({real}){lit(float(info.sample_rate_hz))})
#define DT (({real}){lit(1.0 / float(info.sample_rate_hz))}) /* T = 1/fs as the Python kernel's c2d */
#define FINITE_(v) ((v) - (v) == ZERO) /* false for +-inf and NaN; no math.h */

const {name}_params {name}_exported_params = {{
{exported}
}};

/* The Python kernel's discrete matrices for the exported parameters (c2d, written with repr). */
static const {real} ad0_[{nn}][{nn}] = {ad0};
static const {real} bd0_[{nn}][{mm}] = {bd0};
static const {real} cd0_[{nn}] = {cd0};
static const {real} dd0_[{mm}] = {dd0};
{tustin}{helpers}
const char *{name}_check_params(const {name}_params *p)
{{
{chr(10).join(checks)}
    return 0;
}}

void {name}_reset({name}_state *s)
{{
    int i;
    for (i = 0; i < {nn}; ++i) {{
        s->x[i] = ZERO;
    }}
}}

void {name}_init({name}_state *s)
{{
    int i, j;
    s->p = {name}_exported_params;
    for (i = 0; i < {nn}; ++i) {{
        for (j = 0; j < {nn}; ++j) s->ad[i][j] = ad0_[i][j];
        for (j = 0; j < {mm}; ++j) s->bd[i][j] = bd0_[i][j];
        s->cd[i] = cd0_[i];
    }}
    for (j = 0; j < {mm}; ++j) s->dd[j] = dd0_[j];
    {name}_reset(s);
}}

const char *{name}_set_params({name}_state *s, const {name}_params *p)
{{
    const char *reason = {name}_check_params(p);
{decls}{"    " + real + " w;" if uses_w else ""}
    if (reason) {{
        return reason;
    }}
{zeroing}
{build}
{discretise_call}
    old = s->p;
    (void)old;
{chr(10).join(copy)}
    s->p = *p;
{after}
    return 0;
}}

{signature}
{{
{chr(10).join(step)}
}}
"""
    main = example_main(name, real, precision, inputs, f"A real-time loop calls {name}_step from its sample ISR "
                        f"or RT thread instead, and {name}_set_params between two samples (docs/export.md).")
    return {f"{name}.h": header, f"{name}.c": source, "main.c": main}


def check_lines(spec: LiveSpec, real: str, precision: str, exported: str) -> list[str]:
    """The C of the node's checks of `spec`'s fields on `p`: finite, the descriptor's range, the law's
    rules, the fixed fields unchanged against `exported` (a struct of the exported values)."""
    lit = lambda v: _literal(v, precision)  # noqa: E731
    checks = []
    for f in spec.fields:
        checks.append(f'    if (!FINITE_(p->{f.name})) {{\n        return "{f.name} must be finite";\n    }}')
        unit = f" {f.unit}" if f.unit else ""
        checks.append(f'    if (p->{f.name} < (({real}){lit(f.minimum)})) {{\n'
                      f'        return "{f.name} is below its minimum {f.minimum:g}{unit}";\n    }}')
        checks.append(f'    if (p->{f.name} > (({real}){lit(f.maximum)})) {{\n'
                      f'        return "{f.name} is above its maximum {f.maximum:g}{unit}";\n    }}')
    for cond, reason in spec.rules:
        checks.append(f'    if (!({cond.replace("{real}", real)})) {{\n        return "{ascii_text(reason)}";\n    }}')
    for fixed, _ in spec.fixed:
        checks.append(f'    if (p->{fixed} != {exported}.{fixed}) {{\n        return "{fixed} is fixed in '
                      f'this export ({spec.fixed_reason}): export again to change it";\n    }}')
    return checks


def ascii_text_block(lines: Sequence[str]) -> str:
    return "".join((" * " + ascii_text(line)).rstrip() + "\n" for line in lines)


def tustin_c(n: int, m: int, real: str, suffix: str = "") -> str:
    """scipy's cont2discrete(gbt, alpha = 1/2) for an n-state, m-input, 1-output law, in C."""
    return f"""
/* LU factorisation with partial pivoting of an {n}x{n} matrix in place (as LAPACK dgetrf: the first
 * largest |pivot| of the column); 0 if singular. */
static int lu{suffix}_({real} a[{n}][{n}], int piv[{n}])
{{
    int i, j, k, best;
    {real} big, mag, t;
    for (k = 0; k < {n}; ++k) {{
        best = k;
        big = a[k][k] < ZERO ? -a[k][k] : a[k][k];
        for (i = k + 1; i < {n}; ++i) {{
            mag = a[i][k] < ZERO ? -a[i][k] : a[i][k];
            if (mag > big) {{
                big = mag;
                best = i;
            }}
        }}
        piv[k] = best;
        if (big == ZERO || !FINITE_(big)) {{
            return 0;
        }}
        if (best != k) {{
            for (j = 0; j < {n}; ++j) {{
                t = a[k][j];
                a[k][j] = a[best][j];
                a[best][j] = t;
            }}
        }}
        for (i = k + 1; i < {n}; ++i) {{
            a[i][k] /= a[k][k];
            for (j = k + 1; j < {n}; ++j) {{
                a[i][j] -= a[i][k] * a[k][j];
            }}
        }}
    }}
    return 1;
}}

/* Solve (LU) x = b in place for one right-hand side (column `col` of the n x ncols array b). */
static void lu_solve{suffix}_({real} lu[{n}][{n}], const int piv[{n}], {real} *b, int stride)
{{
    int i, j;
    {real} t;
    for (i = 0; i < {n}; ++i) {{
        if (piv[i] != i) {{
            t = b[i * stride];
            b[i * stride] = b[piv[i] * stride];
            b[piv[i] * stride] = t;
        }}
    }}
    for (i = 0; i < {n}; ++i) {{
        for (j = 0; j < i; ++j) b[i * stride] -= lu[i][j] * b[j * stride];
    }}
    for (i = {n} - 1; i >= 0; --i) {{
        for (j = i + 1; j < {n}; ++j) b[i * stride] -= lu[i][j] * b[j * stride];
        b[i * stride] /= lu[i][i];
    }}
}}

/* (ac, bc, cc, dc) -> (ad, bd, cd, dd) by the bilinear map at T = DT; 0 on failure. */
static int tustin{suffix}_({real} ac[{n}][{n}], {real} bc[{n}][{m}], const {real} cc[{n}],
                   const {real} dc[{m}], {real} ad[{n}][{n}], {real} bd[{n}][{m}], {real} cd[{n}], {real} dd[{m}])
{{
    {real} ima[{n}][{n}], imat[{n}][{n}];
    int piv[{n}], pivt[{n}];
    int i, j, k;
    const {real} h = HALF * DT;        /* alpha * dt */
    const {real} g = (ONE - HALF) * DT; /* (1 - alpha) * dt */
    for (i = 0; i < {n}; ++i) {{
        for (j = 0; j < {n}; ++j) {{
            ima[i][j] = (i == j ? ONE : ZERO) - h * ac[i][j];
            imat[j][i] = ima[i][j];
            ad[i][j] = (i == j ? ONE : ZERO) + g * ac[i][j];
        }}
        for (j = 0; j < {m}; ++j) bd[i][j] = DT * bc[i][j];
        cd[i] = cc[i];
    }}
    if (!lu{suffix}_(ima, piv) || !lu{suffix}_(imat, pivt)) {{
        return 0;
    }}
    for (j = 0; j < {n}; ++j) lu_solve{suffix}_(ima, piv, &ad[0][j], {n});
    for (j = 0; j < {m}; ++j) lu_solve{suffix}_(ima, piv, &bd[0][j], {m});
    lu_solve{suffix}_(imat, pivt, cd, 1);
    for (j = 0; j < {m}; ++j) {{
        {real} cb = cc[0] * bd[0][j];
        for (k = 1; k < {n}; ++k) cb += cc[k] * bd[k][j];
        dd[j] = dc[j] + HALF * cb; /* d + alpha * (c @ bd) */
        if (!FINITE_(dd[j])) return 0;
    }}
    for (i = 0; i < {n}; ++i) {{
        if (!FINITE_(cd[i])) return 0;
        for (j = 0; j < {n}; ++j) if (!FINITE_(ad[i][j])) return 0;
        for (j = 0; j < {m}; ++j) if (!FINITE_(bd[i][j])) return 0;
    }}
    return 1;
}}
"""
