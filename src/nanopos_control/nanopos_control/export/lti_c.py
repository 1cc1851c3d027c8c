"""C99 code of an LTI law's discrete state-space step (the law as `LinearControlLaw.step` runs it).

`LinearControlLaw.step` computes u_k = C x_k + D v_k, then x_{k+1} = A x_k + B v_k, with
v_k = [r_k, *measurement channels] and (A, B, C, D) = `discrete_matrices()` (the continuous
`controller_lti()` discretised at the loop rate, Tustin by default). The generated C does the same
arithmetic with the same numbers: every matrix entry is written with `repr` (the shortest decimal
that reads back as the same double; C99 compilers round decimal literals correctly), the sums run
left to right in the order of numpy's (C x first, then D v, then their sum), and an entry that is
exactly 0 is left out (adding +0·x does not change a finite sum). In double precision the C output
therefore agrees with the Python kernel to rounding (bit-exact where numpy's BLAS also sums left to
right without fused multiply-adds; `-std=c99` turns off GCC's contraction into FMAs).

In float precision the entries are rounded to float and every operation is in float: a different,
nearby law (the poles move by ~1e-7 relative); the tests state the bound observed per scheme.

The module uses no dynamic memory and no library at all (an LTI step needs no math.h). This is the
baked form (matrix entries as literals, no `set_params`), written for an LTI law that has no live form;
every LTI scheme of `EXPORT_SCHEMES` has one (`lti_live.live_spec`: its parameters stay live), and
`export_c` dispatches to it, to PI², RC, the hysteresis compensation and the MRAC.
"""
from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_control.export.schemes import ExportInfo
from nanopos_control.laws.base import LinearControlLaw

PRECISIONS = ("double", "float")
_DISCRETISATIONS = {"tustin": "bilinear (Tustin) map s = (2/T)(z - 1)/(z + 1)",
                    "zoh": "zero-order hold (exact for piecewise-constant inputs)"}


def _literal(value: float, precision: str) -> str:
    if not math.isfinite(value):
        raise ValueError(f"a discrete matrix entry is {value}: the law cannot be exported")
    if precision == "double":
        return repr(float(value))  # shortest round-trip decimal: always has '.' or 'e'
    return f"{float(np.float32(value)):.9e}f"  # 9 significant digits identify a float exactly


def sum_text(terms: list[str]) -> str:
    return " + ".join(terms) if terms else "ZERO"


def products(row: NDArray[np.float64], names: Sequence[str], precision: str) -> list[str]:
    return [f"{_literal(v, precision)} * {n}" for v, n in zip(row, names, strict=True) if v != 0.0]


_ASCII = {"§": "sec. ", "—": "-", "–": "-", "²": "^2", "·": "*", "µ": "u", "λ": "lambda", "ω": "w", "ζ": "zeta",
          "Γ": "Gamma"}


def ascii_text(text: str) -> str:
    """`text` in ASCII for a C comment (the thesis' symbols spelt out; anything else becomes '?')."""
    out = "".join(_ASCII.get(ch, ch) for ch in text)
    return out.encode("ascii", "replace").decode("ascii").replace("*/", "* /")


def void_unused(lines: list[str], names: list[str]) -> list[str]:
    """`(void)name;` for each of `names` no expression in `lines` reads (an input with all-zero gains, a
    state no row uses): -Wall -Werror would refuse the unused variable or parameter."""
    text = "\n".join(line.split("=", 1)[1] if "=" in line else line for line in lines)
    return [f"    (void){n};" for n in names if not re.search(rf"\b{re.escape(n)}\b", text)]


def c_identifier(text: str) -> str:
    """`text` as a C identifier prefix (lower case; other characters become '_')."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", text).lower()
    if not ident or ident[0].isdigit():
        ident = "law_" + ident
    return ident


def header_comment(law: LinearControlLaw, info: ExportInfo, precision: str, name: str) -> str:
    fs = info.sample_rate_hz
    a, _, _, _ = law.discrete_matrices()
    method = getattr(law, "discretisation", "tustin")
    channels = tuple(law.measurement_channels)
    lines = [
        f"{name} - {info.title} (thesis {info.thesis_section}), scheme '{info.scheme}', exported by nanopos.",
        "",
        f"Sample rate fs = {fs!r} Hz (T = {1.0 / fs!r} s): call {name}_step exactly once per sample.",
        f"Discretisation: {_DISCRETISATIONS.get(method, method)} of the continuous law controller_lti(),",
        "as python-control's c2d does it for the Python kernel (nanopos_control.laws.base.LinearControlLaw).",
        f"State order n = {a.shape[0]}; inputs r (reference, m)"
        + "".join(f", {c} ({'V' if c.endswith('voltage') else 'm'})" for c in channels)
        + "; output u (actuator voltage u_a, V, amplifier-output scale).",
        f"Precision: {precision}" + (" (matrix entries exact as in the Python kernel)." if precision == "double"
                                      else " (matrix entries rounded to float: a nearby law, see docs/export.md)."),
        f"Tuned on stage preset {info.preset}. Parameters (SI), BAKED IN at export time:",
    ]
    lines += [f"  {k} = {v!r}" for k, v in info.params.items()]
    lines += [
        "There is no set_params: an LTI law's parameters are inside its discrete matrices;",
        "to change one, export again (nanopos export ... --params FILE).",
    ]
    if info.stage_requirements:
        lines.append("The law relies on these stage settings (set them on the real signal chain):")
        lines += [f"  {k} = {v!r}" for k, v in info.stage_requirements.items()]
    lines += [
        "The output is not saturated here: clamp it to the DAC/amplifier range in the caller",
        "(an integrating law winds up while clamped; see docs/export.md).",
        "No dynamic memory, no library calls.",
    ]
    if info.command:
        lines.append(f"Made by: {info.command}")
    return "/*\n" + "\n".join((" * " + ascii_text(line)).rstrip() for line in lines) + "\n */\n"


def export_lti_c(law: LinearControlLaw, info: ExportInfo, precision: str = "double",
                 name: str | None = None) -> dict[str, str]:
    """{file name: text} of `<name>.h`, `<name>.c` and the example `main.c` for an LTI law."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    name = c_identifier(name or f"nanopos_{info.scheme}")
    macro = name.upper()
    a, b, c, d = (np.asarray(m, dtype=float) for m in law.discrete_matrices())
    n = a.shape[0]
    channels = tuple(law.measurement_channels)
    real = f"{name}_real"
    y_args = ["y"] if len(channels) == 1 else [f"y_{c_identifier(ch)}" for ch in channels]
    signature = f"{real} {name}_step({name}_state *s, {real} r" + "".join(f", {real} {y}" for y in y_args) + ")"
    comment = header_comment(law, info, precision, name)
    measured = f" and the measurement{'s' if len(channels) > 1 else ''} ({', '.join(channels)})" if channels else ""

    header = comment + f"""#ifndef {macro}_H
#define {macro}_H

typedef {precision} {real};

#define {macro}_ORDER {n}
#define {macro}_SAMPLE_RATE_HZ {info.sample_rate_hz!r}
#define {macro}_N_MEASUREMENTS {len(channels)}

/* The law's state x_k (one per loop; plain data, may be static or on the stack). */
typedef struct {{
    {real} x[{max(n, 1)}];
}} {name}_state;

/* Put the law at rest (x = 0); for an LTI law init and reset are the same. */
void {name}_init({name}_state *s);
/* Back to rest (x = 0), e.g. after the loop was opened. */
void {name}_reset({name}_state *s);
/* One sample: u_k from r_k{measured} at sample k, then the state update. */
{signature};

#endif /* {macro}_H */
"""
    inputs = ["r", *y_args]
    xs = [f"x{i}" for i in range(n)]
    body = [f"    const {real} {x} = s->x[{i}];" for i, x in enumerate(xs)]
    out_x = products(c[0], xs, precision)
    out_v = products(d[0], inputs, precision)
    # u = (C x) + (D v), as float(c[0] @ x + d[0] @ v) in LinearControlLaw.step
    body.append(f"    const {real} u = ({sum_text(out_x)}) + ({sum_text(out_v)});")
    for i in range(n):
        ax = products(a[i], xs, precision)
        bv = products(b[i], inputs, precision)
        body.append(f"    s->x[{i}] = ({sum_text(ax)}) + ({sum_text(bv)});")  # x' = (A x) + (B v)
    body += void_unused(body, [*inputs, *xs])
    if n == 0:
        body.append("    (void)s;")
    body.append("    return u;")
    zero = "0.0" if precision == "double" else "0.0f"
    source = f"""/* {name}.c - see {name}.h. Generated: edit the tuning and export again, not this file. */
#include "{name}.h"

#define ZERO (({real}){zero})

void {name}_init({name}_state *s)
{{
    {name}_reset(s);
}}

void {name}_reset({name}_state *s)
{{
    int i;
    for (i = 0; i < {max(n, 1)}; ++i) {{
        s->x[i] = ZERO;
    }}
}}

{signature}
{{
{chr(10).join(body)}
}}
"""
    main = example_main(name, real, precision, ["r", *y_args], f"A real-time loop calls {name}_step from its "
                        "sample ISR or RT thread instead (docs/export.md).")
    return {f"{name}.h": header, f"{name}.c": source, "main.c": main}


def export_c(law: Any, info: ExportInfo, precision: str = "double", name: str | None = None) -> dict[str, str]:
    """{file name: text} of the C module of `law`; ValueError for a law this exporter cannot write yet."""
    if isinstance(law, LinearControlLaw):
        from nanopos_control.export.lti_live import export_live_lti_c, live_spec

        spec = live_spec(info.scheme, law)
        if spec is not None:  # its parameters stay live: set_params rebuilds and discretises in C
            return export_live_lti_c(law, info, spec, precision, name)
        return export_lti_c(law, info, precision, name)
    from nanopos_control.laws.pi_squared import PISquared
    from nanopos_control.laws.repetitive import RepetitiveControl

    if isinstance(law, RepetitiveControl):
        from nanopos_control.export.rc_c import export_rc_c

        return export_rc_c(law, info, precision, name)

    if isinstance(law, PISquared):
        from nanopos_control.export.pi2_c import export_pi2_c

        return export_pi2_c(law, info, precision, name)
    from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation

    if isinstance(law, HysteresisCompensation):
        from nanopos_control.export.hyst_c import export_hysteresis_c

        return export_hysteresis_c(law, info, precision, name)
    if info.scheme == "mrac":
        from nanopos_control.export.mrac_c import export_mrac_c

        return export_mrac_c(law, info, precision, name)
    raise ValueError(f"{type(law).__name__} ({info.scheme}) is not an LTI law: its C export is not written yet")


def describe_state(law: Any) -> str:
    """The state the exported module keeps, in words (for the command line and the benchmark)."""
    if isinstance(law, LinearControlLaw):
        return f"state order {law.discrete_matrices()[0].shape[0]}"
    from nanopos_control.laws.repetitive import RepetitiveControl

    if isinstance(law, RepetitiveControl):
        return f"delay line of {law.delay_line_capacity} samples + filter states"
    from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation

    if isinstance(law, HysteresisCompensation):
        return "state eta_h, v_prev, u_c (fixed compensator parameters; estimators not exported)"
    if hasattr(law, "estimator") and hasattr(law, "update_controller"):  # the MRAC of chapter 6
        reg = law.regressor  # what the C mirrors (export/mrac_c.py)
        states = law.filter_bank[0].shape[0]
        return (f"filter bank of {states} states, regressor filters of {reg.input_filter.a.shape[0]} + "
                f"{reg.output_filter.a.shape[0]}, adaptive law of 17")
    return f"state order {len(law.sigma)} (sigma_1, sigma_2)"


def example_main(name: str, real: str, precision: str, inputs: Sequence[str], note: str, *,
                 static_state: bool = False, libm: bool = False) -> str:
    """The example `main.c` of every export: reads lines of the step's inputs (SI units) from stdin,
    prints u (V) per line; `static_state` for a state too large for the stack (RC's delay buffer)."""
    fmt = "%.17g" if precision == "double" else "%.9g"
    n_in = len(inputs)
    reads = ", ".join(f"&v[{i}]" for i in range(n_in))
    call_args = ", ".join(f"({real})v[{i}]" for i in range(n_in))
    build = f"cc -std=c99 -O2 -o {name} main.c {name}.c" + (" -lm" if libm else "")
    state = f"static {name}_state s; /* static: the state is large */\n\n" if static_state else ""
    local = "" if static_state else f"    {name}_state s;\n"
    return f"""/* main.c - example driver for {name}: reads lines of "{' '.join(inputs)}" (SI units) from stdin,
 * prints u (V) per line. {note}
 * Build: {build} */
#include <stdio.h>
#include "{name}.h"

{state}int main(void)
{{
{local}    double v[{n_in}];
    long line = 0;
    int got;
    {name}_init(&s);
    while ((got = scanf("{' '.join(['%lf'] * n_in)}", {reads})) == {n_in}) {{
        ++line;
        printf("{fmt}\\n", (double){name}_step(&s, {call_args}));
    }}
    if (got != EOF) {{
        fprintf(stderr, "error: sample %ld: expected {n_in} numbers ({' '.join(inputs)})\\n", line + 1);
        return 1;
    }}
    return 0;
}}
"""
