"""The C export of every LTI law (issue 25 items 2–3): compiled with the system compiler, run on the
r, y of a simulated closed loop, its u matches the Python kernel's."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nanopos_control.export import EXPORT_SCHEMES, build_law, default_values, export_c
from nanopos_plant.loop import ClosedLoop
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import FilteredSteps

UM = 1e-6
N_SAMPLES = 2500
MATH_H = {"copysign", "copysignf", "fabs", "fabsf", "exp", "expf", "sqrt", "sqrtf", "acos", "acosf", "cos", "cosf"}
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2"]
# Double: the C program does the arithmetic of LinearControlLaw.step with the same doubles and the same
# summation order; what can differ is numpy's BLAS (blocked or fused sums) in the last bit, and such a
# difference then runs through the state recursion (poles ≤ 1: it does not grow). 1e-12 of the largest
# |u| is the issue's bound, ~5000 ulp: far above that drift, far below any real difference (a wrong
# entry, a wrong order of state and output, a swapped input all give O(1) errors).
DOUBLE_REL = 1e-12
# Float: the matrices rounded to float and float arithmetic (eps 6e-8) are a nearby law. Observed on
# these 2500-sample runs, max |Δu| / max |u|: integral 7e-7, ppf 4e-7, irc 5e-7, iff 4.5e-6, psd 1.0e-6,
# di 1.1e-6, mrc 3.3e-6, pi 8.4e-6, pi2 8.5e-8, feedforward 8.7e-8, mrac 1.4e-5 (IFF's and PI's realisations carry
# entries of 1e7–1e10 next to O(1) ones; the MRAC integrates its adaptive law in float). 5e-5 (3.5x the worst,
# 6x the worst LTI law, ~800 float eps) is the stated bound
# (docs/export.md); a broken float export is off by O(1). Longer runs drift further (an integrator sums
# float rounding), see docs/export.md.
FLOAT_REL = 5e-5


def _cc() -> str:
    cc = shutil.which("cc")
    assert cc is not None, "the system C compiler cc is needed (issue 25 item 3: the test is skipped nowhere)"
    return cc


def closed_loop_run(law: Any, info: Any, n: int = N_SAMPLES, trajectory: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """(inputs [r, *channels] per sample, u) of a simulated closed loop with `law` on the stage of
    `info` (its stage settings applied), the Python per-sample path (compiled=False: u is law.step's
    own output)."""
    stage = SimulatedStage(info.preset, seed=7)
    stage.apply_requirements(info.stage_requirements)  # PI²'s filters are the node's, not the law's
    fs = stage.sample_rate_hz
    if trajectory is None:
        trajectory = FilteredSteps([0.0, 2 * UM, -1 * UM, 0.5 * UM], n / fs / 4, fs, 2000.0)
    role = "feedback" if law.measurement_channels else "feedforward"  # u = r/K reads no measurement
    loop = ClosedLoop(stage, trajectory, compiled=False, **{role: [law]})
    rec = loop.run(n)
    columns = [rec.r] + [getattr(rec, ch) for ch in law.measurement_channels]
    return np.column_stack(columns), rec.u


def compile_export(files: dict[str, str], where: Path) -> Path:
    where.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (where / name).write_text(text, encoding="ascii")
    module = next(name for name in files if name.endswith(".c") and name != "main.c")
    # the module alone: it must reference no library symbol at all (no libc, no libm)
    subprocess.run([_cc(), *CFLAGS, "-c", module, "-o", "module.o"], cwd=where, check=True, capture_output=True)
    undefined = [line.split()[-1] for line in subprocess.run(  # lines "U name"
        ["nm", "-u", "module.o"], cwd=where, check=True, capture_output=True, text=True).stdout.splitlines()
        if line.strip()]
    # ... but math.h (PI²'s copysign/fabs, which GCC inlines anyway)
    assert set(undefined) <= MATH_H, f"{module} calls into a library: {undefined}"
    subprocess.run([_cc(), *CFLAGS, "-o", "law", "main.c", module, "-lm"], cwd=where, check=True,
                   capture_output=True)
    return where / "law"


def run_program(program: Path, inputs: np.ndarray) -> np.ndarray:
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in inputs) + "\n"  # repr: exact doubles
    done = subprocess.run([str(program)], input=text, capture_output=True, text=True, check=True, timeout=30)
    return np.array([float(line) for line in done.stdout.split()])


def _export_and_run(scheme: str, precision: str, tmp_path: Path) -> tuple[np.ndarray, np.ndarray]:
    law, info = build_law(scheme, default_values(scheme))
    inputs, u_python = closed_loop_run(law, info)
    # a run worth comparing on: the loop is stable and the law's output moves, within the amplifier's range
    assert 1.0 < np.max(np.abs(u_python)) < 110.0, f"{scheme}: max |u| {np.max(np.abs(u_python)):.3g} V"
    program = compile_export(export_c(law, info, precision), tmp_path / f"{scheme}_{precision}")
    u_c = run_program(program, inputs)
    assert u_c.shape == u_python.shape
    return u_c, u_python


def _relative(u_c: np.ndarray, u_python: np.ndarray) -> float:
    # relative to the largest |u| of the run: per-sample ratios are meaningless where u crosses 0
    return float(np.max(np.abs(u_c - u_python)) / np.max(np.abs(u_python)))


# RC needs a periodic reference whose period its delay line holds, the hysteresis compensation a stage with
# hysteresis and a feed-forward role: their own tests below; the MRAC's kernel is nanopos_ident's (which
# depends on this package): its tests are test/test_export_mrac_c.py
STEPPED = tuple(name for name in EXPORT_SCHEMES if name not in ("rc", "hysteresis", "mrac"))


@pytest.mark.parametrize("scheme", STEPPED)
def test_exported_double_law_matches_the_python_kernel(scheme: str, tmp_path: Path) -> None:
    u_c, u_python = _export_and_run(scheme, "double", tmp_path)
    assert _relative(u_c, u_python) <= DOUBLE_REL


@pytest.mark.parametrize("scheme", STEPPED)
def test_exported_float_law_stays_within_its_stated_bound(scheme: str, tmp_path: Path) -> None:
    u_c, u_python = _export_and_run(scheme, "float", tmp_path)
    assert _relative(u_c, u_python) <= FLOAT_REL


def test_export_follows_a_parameter_change(tmp_path: Path) -> None:
    """The exported numbers are the law's: doubling k_i changes the C output as it changes Python's."""
    values = default_values("integral")
    law, info = build_law("integral", values)
    inputs, _ = closed_loop_run(law, info, 500)
    doubled, info2 = build_law("integral", {"integral_gain": 2 * values["integral_gain"]})
    u_ref = np.array([doubled.step(*_samples(row)) for row in inputs])
    u_c = run_program(compile_export(export_c(doubled, info2), tmp_path / "doubled"), inputs)
    assert _relative(u_c, u_ref) <= DOUBLE_REL
    original = run_program(compile_export(export_c(law, info), tmp_path / "original"), inputs)
    assert _relative(original, u_ref) > 0.1  # the two exports differ as the two laws do


def _samples(row: np.ndarray) -> tuple[Any, Any]:
    from nanopos_plant.models.samples import ReferenceSample, StageSample

    return ReferenceSample(position=float(row[0])), StageSample(displacement=float(row[1]))


def test_bad_parameters_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="integral_gain must be a finite number > 0"):
        build_law("integral", {"integral_gain": -1.0})
    with pytest.raises(ValueError, match="has no parameter 'integral_gian'"):
        build_law("integral", {"integral_gian": 1.0})
    with pytest.raises(ValueError, match="needs filter_cutoff_hz"):
        build_law("di", {"integral_gain": 1e10})
    with pytest.raises(ValueError, match="cannot be exported"):
        build_law("creep", {})  # appendix C.4's creep compensation: not exported (docs/export.md)
    with pytest.raises(ValueError, match="filter_order must be an integer"):
        build_law("pi2", {**default_values("pi2"), "filter_order": 2.5})


PI2_DRIVER = r"""
#include <stdio.h>
#include "nanopos_pi2.h"

int main(void)
{
    nanopos_pi2_state s;
    nanopos_pi2_params good, bad;
    const char *why;
    double r, y, u;
    long k = 0;
    nanopos_pi2_init(&s);
    good = s.p;
    good.integral_gain = GOOD_KI;
    good.double_integral_gain = GOOD_KII;
    bad = good;
    bad.threshold = -1.0;
    while (scanf("%lf %lf", &r, &y) == 2) {
        if (k == SWITCH) {
            why = nanopos_pi2_set_params(&s, &good);
            if (why) {
                fprintf(stderr, "%s\n", why);
                return 1;
            }
            why = nanopos_pi2_set_params(&s, &bad);
            printf("refused: %s\n", why ? why : "(accepted)");
        }
        u = nanopos_pi2_step(&s, r, y); /* before reading s.saturated: argument order is unspecified */
        printf("%.17g %d\n", u, s.saturated);
        ++k;
    }
    return 0;
}
"""


def test_exported_pi2_is_bit_exact_through_both_modes_and_a_live_change(tmp_path: Path) -> None:
    """PI² (§3.6): the C step mirrors PISquared.step operation by operation, so in double it is the same
    number (no BLAS involved, no FMA under -std=c99); the run crosses the anti-windup's saturated mode
    (|ς| > μ, (3.65)) and back; set_params rescales σ as the Python does and refuses a bad μ with the
    rule of PISquaredParams.validated(), keeping the parameters in force."""
    import dataclasses

    from nanopos_control.laws.pi_squared import PISquared
    from nanopos_plant.models.samples import ReferenceSample, StageSample

    values = default_values("pi2")
    law, info = build_law("pi2", values)
    inputs, _ = closed_loop_run(law, info)
    switch = N_SAMPLES // 2
    good = dataclasses.replace(law.params, integral_gain=0.5 * law.params.integral_gain,
                               double_integral_gain=2.0 * law.params.double_integral_gain)
    replay = PISquared(law.params, law.sample_rate_hz)
    u_py, saturated = [], []
    for k, (r, y) in enumerate(inputs):
        if k == switch:
            replay.set_params(good)
            with pytest.raises(ValueError, match=r"threshold must be finite and > 0 \(3.60\)") as refused:
                replay.set_params(dataclasses.replace(good, threshold=-1.0))
            assert replay.params == good
        u_py.append(replay.step(ReferenceSample(float(r)), StageSample(float(y))))
        saturated.append(replay.saturated)
    assert 0 < sum(saturated) < len(saturated), "the run must cross both modes of the anti-windup"
    where = tmp_path / "pi2"
    compile_export(export_c(law, info), where)
    (where / "driver.c").write_text(PI2_DRIVER, encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, f"-DGOOD_KI={good.integral_gain!r}", f"-DGOOD_KII={good.double_integral_gain!r}",
                    f"-DSWITCH={switch}", "-o", "driver", "driver.c", "nanopos_pi2.c", "-lm"], cwd=where,
                   check=True, capture_output=True)
    text = "\n".join(f"{float(r)!r} {float(y)!r}" for r, y in inputs) + "\n"
    out = subprocess.run([str(where / "driver")], input=text, capture_output=True, text=True, check=True,
                         timeout=30).stdout.splitlines()
    message = next(line for line in out if line.startswith("refused: "))
    assert message.startswith("refused: threshold must be finite and > 0 (3.60)")
    assert str(refused.value).startswith("threshold must be finite and > 0 (3.60)")
    rows = [line.split() for line in out if not line.startswith("refused: ")]
    u_c = np.array([float(u) for u, _ in rows])
    np.testing.assert_array_equal(u_c, np.array(u_py))  # bit for bit, both modes, across the change
    assert [flag == "1" for _, flag in rows] == saturated


# RC in float: the R = W_T⁻¹Q filter's high-frequency gain (~640) and the delay loop amplify the float
# rounding of the error: observed 1.25e-4 (Lagrange) and 1.23e-4 (Thiran); bound 5e-4 (4x).
RC_FLOAT_REL = 5e-4


@pytest.mark.parametrize("delay_filter", ["lagrange", "thiran"])
def test_exported_rc_matches_the_python_kernel_while_it_learns(delay_filter: str, tmp_path: Path) -> None:
    """RC around PI (§4.3.1): a 200 Hz triangle, the period (5 ms = 469 samples of τ̃_p) held by the delay
    line; over 6 periods the internal model learns (the error falls), and the C u follows the Python's."""
    from nanopos_plant.models.trajectories import ModifiedTriangle

    period = 0.005
    values = {**default_values("rc"), "reference_period_s": period, "max_period_s": 0.01,
              "delay_filter": delay_filter}  # τ_δ: Table 4.4's (25 Hz) value, a choice here
    law, info = build_law("rc", values)
    fs = info.sample_rate_hz
    n = int(6 * period * fs)
    inputs, u_python = closed_loop_run(law, info, n, ModifiedTriangle(1 * UM, 1 / period, fs))
    assert 1.0 < np.max(np.abs(u_python)) < 110.0
    error = inputs[:, 0] - inputs[:, 1]
    per = int(period * fs)
    first, last = np.sqrt(np.mean(error[:per] ** 2)), np.sqrt(np.mean(error[-per:] ** 2))
    # r − y_m keeps W_a's lag, which RC (acting on ē = W_a r − y_m) does not remove: 7.4e-7 → 2.7e-7 m seen
    assert last < first / 2, f"the internal model must learn: rms error {first:.3g} -> {last:.3g} m"
    for precision, bound in (("double", DOUBLE_REL), ("float", RC_FLOAT_REL)):
        program = compile_export(export_c(law, info, precision), tmp_path / f"rc_{precision}")
        assert _relative(run_program(program, inputs), u_python) <= bound, precision


SET_PARAMS_DRIVER = r"""
#include <stdio.h>
#include "NAME.h"

int main(void)
{
    NAME_state s;
    NAME_params good, bad;
    const char *why;
    double v[N_IN];
    long k = 0;
    int i;
    NAME_init(&s);
    good = s.p;
    GOOD_EDITS
    bad = good;
    BAD_EDITS
    for (;;) {
        for (i = 0; i < N_IN; ++i) {
            if (scanf("%lf", &v[i]) != 1) {
                return 0;
            }
        }
        if (k == SWITCH) {
            why = NAME_set_params(&s, &bad);
            printf("refused: %s\n", why ? why : "(accepted)");
            why = NAME_set_params(&s, &good);
            if (why) {
                fprintf(stderr, "%s\n", why);
                return 1;
            }
        }
        printf("%.17g\n", (double)NAME_step(&s, STEP_ARGS));
        ++k;
    }
}
"""


def run_set_params_driver(files: dict[str, str], where: Path, name: str, n_inputs: int, switch: int,
                          good: str, bad: str, inputs: np.ndarray) -> tuple[str, np.ndarray]:
    """Compile the export with a driver that, at sample `switch`, first tries `bad` (C statements on
    `bad`, starting from `good`), which must be refused, then applies `good` (statements on `good`, from
    the exported parameters); returns (the refusal line, u per sample)."""
    compile_export(files, where)
    driver = (SET_PARAMS_DRIVER.replace("NAME", name).replace("N_IN", str(n_inputs)).replace("SWITCH", str(switch))
              .replace("GOOD_EDITS", good).replace("BAD_EDITS", bad)
              .replace("STEP_ARGS", ", ".join(f"v[{i}]" for i in range(n_inputs))))
    (where / "driver.c").write_text(driver, encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "driver", "driver.c", f"{name}.c", "-lm"], cwd=where, check=True,
                   capture_output=True)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in inputs) + "\n"
    out = subprocess.run([str(where / "driver")], input=text, capture_output=True, text=True, check=True,
                         timeout=60).stdout.splitlines()
    refused = [line for line in out if line.startswith("refused: ")]
    assert len(refused) == 1, out[:3]
    return refused[0][len("refused: "):], np.array([float(x) for x in out if not x.startswith("refused: ")])


# Hysteresis compensation (CH inverse) in float: (2.11) divides by c and the observer's Lambert W runs in
# float (eps 1.2e-7); the run below, observed: 1.6e-6 relative (double: 6.6e-15). Bound 1e-5 (6x); a broken
# export is off by O(1).
HYSTERESIS_FLOAT_REL = 1e-5


def hysteresis_run(law: Any, info: Any, n: int = N_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """(inputs [r, w], u) of the compensator as the feed-forward law of a simulated Table 2.1 stage whose
    actuator has the hysteresis of another Table 2.1 row (so the inverse does not cancel it exactly and
    the integral action has work), driven by a 2 µm, 50 Hz sine: 2.5 periods, both observer branches."""
    from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
    from nanopos_plant.models.presets import as_preset
    from nanopos_plant.models.trajectories import Sinusoid

    preset = info.preset
    actual = table_2_1_params("7.5um_5hz").on_stage(float(as_preset(preset).model.dc_gain()))
    stage = SimulatedStage(preset, seed=7, input_nonlinearities=[ColemanHodgdon(actual)])
    fs = stage.sample_rate_hz
    loop = ClosedLoop(stage, Sinusoid(2 * UM, 50.0, fs), compiled=False, feedforward=[law])
    rec = loop.run(n)
    return np.column_stack([rec.r, getattr(rec, law.params.measurement_channel)]), rec.u


def _hysteresis_law(**changes: Any) -> tuple[Any, Any]:
    values = {**default_values("hysteresis"), "integral_gain": 1e8, **changes}  # k_i: stable here (2e9 is not)
    return build_law("hysteresis", values)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_exported_hysteresis_compensation_matches_the_python_kernel(precision: str, tmp_path: Path) -> None:
    """The CH inverse (2.11) with its exact observer step (2.29)–(2.30) and the integral action (2.37):
    the C u follows the Python kernel's on the r, w of a simulated run over both branches of (2.13)."""
    law, info = _hysteresis_law()
    inputs, u_python = hysteresis_run(law, info)
    assert 0.5 < np.max(np.abs(u_python)) < 110.0
    assert law.estimates()["eta_h"] != 0.0 and np.max(inputs[:, 0]) > 0 > np.min(inputs[:, 0])
    program = compile_export(export_c(law, info, precision), tmp_path / f"hyst_{precision}")
    u_c = run_program(program, inputs)
    # the inverse is not the identity here: u departs from the linear r/K by the compensation
    gain = law.estimates()["gain"]
    assert np.max(np.abs(u_python - inputs[:, 0] / gain)) > 0.05 * np.max(np.abs(u_python))
    bound = DOUBLE_REL if precision == "double" else HYSTERESIS_FLOAT_REL
    assert _relative(u_c, u_python) <= bound


def test_hysteresis_export_states_what_is_not_exported_and_keeps_the_estimators_off() -> None:
    """The online RLS is not exported: a file with the estimators on exports the fixed initial estimates,
    and the note and the header say so."""
    law, info = _hysteresis_law(adapt_hysteresis=True, adapt_gain=True, forgetting_rate=3.0)
    assert not law.params.adapt_hysteresis and not law.params.adapt_gain
    assert any("adapt_hysteresis and adapt_gain true" in note for note in info.notes)
    assert any("forgetting_rate" in note for note in info.notes)
    header = export_c(law, info)["nanopos_hysteresis.h"]
    assert "NOT exported: the online identification" in header
    assert "adapt_hysteresis and adapt_gain true" in header
    with pytest.raises(ValueError, match="integral_gain must be >= 0"):
        _hysteresis_law(integral_gain=-1.0)


def test_exported_hysteresis_set_params_matches_the_python_change_and_refuses_as_the_node(tmp_path: Path) -> None:
    """A live change of integral_gain and compensate at sample k gives the u of the Python kernel with the
    same change at the same sample; a negative k_i is refused by both (the old values stay in force)."""
    import dataclasses

    from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation
    from nanopos_plant.models.samples import ReferenceSample, StageSample

    law, info = _hysteresis_law()
    inputs, _ = hysteresis_run(law, info)
    switch = N_SAMPLES // 2
    replay = HysteresisCompensation(law.params, law.sample_rate_hz)
    good = dataclasses.replace(law.params, integral_gain=2e8, compensate=False)
    u_py = []
    for k, (r, w) in enumerate(inputs):
        if k == switch:
            with pytest.raises(ValueError, match=r"integral_gain must be >= 0 \(2.37\)") as refused:
                replay.set_params(dataclasses.replace(good, integral_gain=-1.0))
            assert replay.params == law.params
            replay.set_params(good)
        u_py.append(replay.step(ReferenceSample(float(r)), StageSample(float(w))))
    message, u_c = run_set_params_driver(
        export_c(law, info), tmp_path / "hyst_set", "nanopos_hysteresis", 2, switch,
        "good.integral_gain = 2e8; good.compensate = 0;", "bad.integral_gain = -1.0;", inputs)
    assert str(refused.value).startswith(message) and message == "integral_gain must be >= 0 (2.37)"
    assert _relative(u_c, np.array(u_py)) <= DOUBLE_REL
    # the change shows: without it the second half would follow the exported law
    assert _relative(u_c[switch + 10:], run_program(compile_export(export_c(law, info), tmp_path / "h0"),
                                                     inputs)[switch + 10:]) > 1e-3


# -- live set_params of the LTI laws (issue 25 item 3) -------------------------------------------------
# (scheme, the accepted live change: field -> factor on the exported value)
LIVE_CHANGES = {
    "integral": {"integral_gain": 1.5},
    "ppf": {"damping_gain": 0.8, "damping_frequency_hz": 1.1, "tracking_gain": 1.3},
    "irc": {"damping_gain": 1.2, "feedthrough": 0.9, "tracking_gain": 0.7},
    "iff": {"integral_gain": 1.3, "split_frequency_hz": 1.5},
    "psd": {"integral_gain": 0.6},
    "di": {"integral_gain": 1.4, "filter_cutoff_hz": 0.9},
    "pi": {"proportional_gain": 1.5, "integral_gain": 0.5, "filter_cutoff_hz": 1.2},
    "feedforward": {"linear_gain": 0.8},
    "mrc": {"plant_gain": 1.2, "plant_damping": 1.5, "plant_stiffness": 0.95},  # the nominal plant (3.49)
}


def _node_reason(scheme: str, law: Any, field: str, value: float) -> str | None:
    """Why the scheme's controller node refuses `field = value` (None: accepted): its parameter
    descriptor's range (check_value), then the params' validated() and the law's set_params."""
    import dataclasses
    from importlib import import_module

    from nanopos_plant.nodes.common import check_value, specs_from_dataclass

    binding = import_module(f"nanopos_control.nodes.{scheme}_controller_node").BINDING
    specs = {s.name: s for s in specs_from_dataclass(binding.params_type, binding.docs, law.params,
                                                     binding.read_only)}
    try:
        check_value(specs[field], value)
        replica = type(law)(law.params, law.sample_rate_hz)
        replica.set_params(dataclasses.replace(law.params, **{field: value}))
    except ValueError as error:
        return str(error)
    return None


def _without_value(message: str) -> str:
    """The node's message without the value it quotes (the C strings have none), in ASCII."""
    import re

    from nanopos_control.export.lti_c import ascii_text

    message = re.sub(r" = \S+ is (below|above)", r" is \1", message)
    return ascii_text(re.sub(r",? got \S+$", "", message))


CHECK_DRIVER = r"""
#include <stdio.h>
#include "NAME.h"

int main(void)
{
    NAME_params p;
    int field;
    double value;
    const char *why;
    while (scanf("%d %lf", &field, &value) == 2) {
        p = NAME_exported_params;
        switch (field) {
FIELD_CASES
        default: return 2;
        }
        why = NAME_check_params(&p);
        printf("%s\n", why ? why : "(accepted)");
    }
    return 0;
}
"""


@pytest.mark.parametrize("scheme", list(LIVE_CHANGES))
def test_exported_lti_set_params_refuses_what_the_node_refuses(scheme: str, tmp_path: Path) -> None:
    """Every live field against bad values (negative, 0, above the node's maximum, inf, NaN, the Nyquist
    frequency for a filter): C's check_params refuses exactly what the node refuses, for the same reason."""
    import math

    from nanopos_control.export.lti_live import live_spec

    law, info = build_law(scheme, default_values(scheme))
    spec = live_spec(scheme, law)
    assert spec is not None
    where = tmp_path / scheme
    name = f"nanopos_{scheme}"
    compile_export(export_c(law, info), where)
    cases = "\n".join(f"        case {i}: p.{f.name} = value; break;" for i, f in enumerate(spec.fields))
    (where / "check.c").write_text(CHECK_DRIVER.replace("NAME", name).replace("FIELD_CASES", cases), encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "check", "check.c", f"{name}.c"], cwd=where, check=True, capture_output=True)
    trials = []
    for i, f in enumerate(spec.fields):
        exported = float(getattr(law.params, f.name))
        values = [-1.0, 0.0, 10.0 * f.maximum, math.inf, -math.inf, math.nan, 2.0 * exported]
        if f.name == "filter_cutoff_hz":
            values += [info.sample_rate_hz / 2, 0.9 * info.sample_rate_hz / 2]
        trials += [(i, f.name, v) for v in values]
    text = "\n".join(f"{i} {v!r}" for i, _, v in trials).replace("nan", "nan").replace("inf", "inf") + "\n"
    out = subprocess.run([str(where / "check")], input=text, capture_output=True, text=True, check=True,
                         timeout=30).stdout.splitlines()
    assert len(out) == len(trials)
    refused = 0
    for (_, field, value), c_reason in zip(trials, out, strict=True):
        node = _node_reason(scheme, law, field, value)
        if node is None:
            assert c_reason == "(accepted)", f"{field} = {value}: C refused ({c_reason}), the node accepts"
        else:
            refused += 1
            assert c_reason == _without_value(node), f"{field} = {value}: node {node!r}, C {c_reason!r}"
    assert refused >= 5 * len(spec.fields)  # the battery is mostly bad values (PI's k_p = 0 is valid)


@pytest.mark.parametrize("scheme", list(LIVE_CHANGES))
def test_exported_lti_set_params_gives_the_python_u_after_the_change(scheme: str, tmp_path: Path) -> None:
    """A live change at sample k of a closed-loop run: the C u (the new law discretised in C) follows the
    Python kernel's with the same set_params at the same sample; a refused set before it changes nothing."""
    import dataclasses

    from nanopos_plant.models.samples import ReferenceSample, StageSample

    law, info = build_law(scheme, default_values(scheme))
    inputs, _ = closed_loop_run(law, info)
    switch = N_SAMPLES // 2
    change = {k: factor * float(getattr(law.params, k)) for k, factor in LIVE_CHANGES[scheme].items()}
    first = next(iter(change))
    replay = type(law)(law.params, law.sample_rate_hz)
    channels = law.measurement_channels
    u_py = []
    for k, row in enumerate(inputs):
        if k == switch:
            with pytest.raises(ValueError):
                replay.set_params(dataclasses.replace(law.params, **{first: -1.0}))
            replay.set_params(dataclasses.replace(law.params, **change))
        sample = StageSample(**{"displacement": 0.0,  # feed-forward: no measurement read
                                **{ch: float(v) for ch, v in zip(channels, row[1:], strict=True)}})
        u_py.append(replay.step(ReferenceSample(float(row[0])), sample))
    good = " ".join(f"good.{k} = {v!r};" for k, v in change.items())
    message, u_c = run_set_params_driver(export_c(law, info), tmp_path / scheme, f"nanopos_{scheme}",
                                         inputs.shape[1], switch, good, f"bad.{first} = -1.0;", inputs)
    assert message.startswith(f"{first} is below its minimum")
    u_py_arr = np.array(u_py)
    assert _relative(u_c, u_py_arr) <= DOUBLE_REL
    # the change shows in u: the run without it differs after the switch
    unchanged = run_program(compile_export(export_c(law, info), tmp_path / f"{scheme}_0"), inputs)
    assert _relative(unchanged[switch + 1:], u_py_arr[switch + 1:]) > 1e-4


def test_live_ranges_are_the_controller_nodes() -> None:
    """The C range checks copy the nodes' parameter descriptors: they must not drift apart."""
    from importlib import import_module

    from nanopos_control.export.lti_live import live_spec

    for scheme in LIVE_CHANGES:
        law, _ = build_law(scheme, default_values(scheme))
        spec = live_spec(scheme, law)
        assert spec is not None
        docs = import_module(f"nanopos_control.nodes.{scheme}_controller_node").BINDING.docs
        for f in spec.fields:
            _, unit, minimum, maximum = docs[f.name][:4]
            assert (f.unit, f.minimum, f.maximum) == (unit, minimum, maximum), (scheme, f.name)


RC_PERIOD_DRIVER = r"""
#include <stdio.h>
#include "nanopos_rc.h"

int main(void)
{
    static nanopos_rc_state s;
    double r, y, period, advance;
    long k = 0;
    const char *why;
    nanopos_rc_init(&s);
    while (scanf("%lf %lf", &r, &y) == 2) {
        if (k == SWITCH) {
            why = nanopos_rc_set_period(&s, BAD_PERIOD, ADVANCE);
            printf("refused: %s\n", why ? why : "(accepted)");
            why = nanopos_rc_set_period(&s, GOOD_PERIOD, ADVANCE);
            if (why) {
                fprintf(stderr, "%s\n", why);
                return 1;
            }
        }
        printf("%.17g\n", (double)nanopos_rc_step(&s, (nanopos_rc_real)r, (nanopos_rc_real)y));
        ++k;
    }
    (void)period;
    (void)advance;
    return 0;
}
"""

RC_CHECK_DRIVER = r"""
#include <stdio.h>
#include "nanopos_rc.h"

int main(void)
{
    double period, advance;
    const char *why;
    while (scanf("%lf %lf", &period, &advance) == 2) {
        why = nanopos_rc_check_period((nanopos_rc_real)period, (nanopos_rc_real)advance);
        printf("%s\n", why ? why : "(accepted)");
    }
    return 0;
}
"""


@pytest.mark.parametrize("delay_filter", ["lagrange", "thiran"])
def test_exported_rc_set_period_matches_the_python_change(delay_filter: str, tmp_path: Path) -> None:
    """RC's live period (the rc_controller node's reference_period_s, `set_period`): a change half-way
    through a learning run recomputes the delay taps in C as fractional_delay.py does; the C u follows the
    Python kernel's with the same set_period at the same sample; a period the buffer cannot hold is refused."""
    from nanopos_plant.models.samples import ReferenceSample, StageSample
    from nanopos_plant.models.trajectories import ModifiedTriangle

    period = 0.005
    values = {**default_values("rc"), "reference_period_s": period, "max_period_s": 0.01,
              "delay_filter": delay_filter}
    law, info = build_law("rc", values)
    fs = info.sample_rate_hz
    n = int(6 * period * fs)
    inputs, _ = closed_loop_run(law, info, n, ModifiedTriangle(1 * UM, 1 / period, fs))
    switch, new_period, advance = n // 2, 0.00523, float(values["delay_advance_s"])
    replay, _ = build_law("rc", values)
    u_py = []
    for k, (r, y) in enumerate(inputs):
        if k == switch:
            with pytest.raises(ValueError, match="does not fit the delay buffer"):
                replay.set_period(0.02, advance)
            old_taps = replay.discrete_form()[0].taps
            replay.set_period(new_period, advance)
            assert not np.array_equal(old_taps, replay.discrete_form()[0].taps)
        u_py.append(replay.step(ReferenceSample(float(r)), StageSample(float(y))))
    where = tmp_path / delay_filter
    compile_export(export_c(law, info), where)
    driver = (RC_PERIOD_DRIVER.replace("SWITCH", str(switch)).replace("BAD_PERIOD", "0.02")
              .replace("GOOD_PERIOD", repr(new_period)).replace("ADVANCE", repr(advance)))
    (where / "driver.c").write_text(driver, encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "driver", "driver.c", "nanopos_rc.c"], cwd=where, check=True,
                   capture_output=True)
    text = "\n".join(f"{float(r)!r} {float(y)!r}" for r, y in inputs) + "\n"
    out = subprocess.run([str(where / "driver")], input=text, capture_output=True, text=True, check=True,
                         timeout=60).stdout.splitlines()
    assert out[switch].startswith("refused: period_s exceeds max_period_s 0.01 s")
    u_c = np.array([float(v) for v in out if not v.startswith("refused: ")])
    assert _relative(u_c, np.array(u_py)) <= DOUBLE_REL
    unchanged = run_program(compile_export(export_c(law, info), tmp_path / f"{delay_filter}_0"), inputs)
    assert _relative(unchanged[switch + 1:], np.array(u_py)[switch + 1:]) > 1e-4  # the change shows


def test_exported_rc_check_period_refuses_what_the_node_refuses(tmp_path: Path) -> None:
    """reference_period_s / delay_advance_s against the rc_controller node: its descriptor ranges, the new
    RepetitiveParams' validated(), then set_period (the delay line's limits)."""
    import copy
    import dataclasses
    import math

    from nanopos_control.nodes.rc_controller_node import RC_DOCS
    from nanopos_plant.nodes.common import ParameterSpec, check_value

    values = {**default_values("rc"), "reference_period_s": 0.005, "max_period_s": 0.01}
    law, info = build_law("rc", values)
    where = tmp_path / "rc"
    compile_export(export_c(law, info), where)
    (where / "check.c").write_text(RC_CHECK_DRIVER, encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "check", "check.c", "nanopos_rc.c"], cwd=where, check=True,
                   capture_output=True)
    adv = float(values["delay_advance_s"])
    trials = [(p, adv) for p in (-1.0, 0.0, math.inf, math.nan, 2e3, 0.011, 0.0099, 0.004, 1e-5, adv, 2 * adv)]
    trials += [(0.005, a) for a in (-1.0, math.inf, 0.005, 0.0049999, 0.0, 1e4)]
    out = subprocess.run([str(where / "check")], input="\n".join(f"{p!r} {a!r}" for p, a in trials) + "\n",
                         capture_output=True, text=True, check=True, timeout=30).stdout.splitlines()
    specs = {name: ParameterSpec(name, 0.0, doc[0], doc[1], doc[2], doc[3]) for name, doc in RC_DOCS.items()}
    refused = 0
    for (period, advance), c_reason in zip(trials, out, strict=True):
        try:
            check_value(specs["reference_period_s"], period)
            check_value(specs["delay_advance_s"], advance)
            dataclasses.replace(law.params, period_s=period, delay_advance_s=advance).validated()
            copy.deepcopy(law).set_period(period, advance)
            node = None
        except ValueError as error:
            node = str(error)
        if node is None:
            assert c_reason == "(accepted)", f"{period}, {advance}: C refused ({c_reason}), the node accepts"
        else:
            refused += 1
            assert c_reason != "(accepted)", f"{period}, {advance}: the node refuses ({node}), C accepts"
            assert c_reason.split()[0] == node.split()[0], (period, advance, node, c_reason)
    assert refused >= 10


@pytest.mark.parametrize(("scheme", "bad_edits", "reason"), [
    ("pi", ("bad.filter_order = 3;", "bad.reference_filter = 0;"), "it sets the state order"),
    ("mrc", ("bad.filter_cutoff_hz = 2500.0;", "bad.observer_cutoff_hz = 2000.0;"),
     "it sets the pieces of the synthesis (E.6)"),
])
def test_exported_set_params_refuses_a_change_of_what_is_fixed(scheme: str, bad_edits: tuple[str, ...], reason: str,
                                                             tmp_path: Path) -> None:
    """PI's filter_order and reference_filter set the state order of the export, MRC's cut-offs the pieces
    of its Sylvester system: a set changing them is refused (export again), which the node would accept;
    the old law stays in force."""
    law, info = build_law(scheme, default_values(scheme))
    inputs, u_python = closed_loop_run(law, info, 400)
    for bad in bad_edits:
        field = bad.split(".")[1].split(" ")[0]
        message, u_c = run_set_params_driver(export_c(law, info), tmp_path / field, f"nanopos_{scheme}", 2, 200, "",
                                             bad, inputs)
        assert message == f"{field} is fixed in this export ({reason}): export again to change it"
        assert _relative(u_c, u_python) <= DOUBLE_REL  # `good` is the exported set: nothing changed


RC_INNER_DRIVER = r"""
#include <stdio.h>
#include "nanopos_rc.h"

int main(void)
{
    static nanopos_rc_state s;
    nanopos_rc_inner_params good, bad;
    double r, y;
    long k = 0;
    const char *why;
    nanopos_rc_init(&s);
    good = s.ip;
    GOOD_EDITS
    bad = good;
    bad.integral_gain = -1.0;
    while (scanf("%lf %lf", &r, &y) == 2) {
        if (k == SWITCH) {
            why = nanopos_rc_set_inner(&s, &bad);
            printf("refused: %s\n", why ? why : "(accepted)");
            why = nanopos_rc_set_inner(&s, &good);
            if (why) {
                fprintf(stderr, "%s\n", why);
                return 1;
            }
        }
        printf("%.17g\n", (double)nanopos_rc_step(&s, (nanopos_rc_real)r, (nanopos_rc_real)y));
        ++k;
    }
    return 0;
}
"""


@pytest.mark.parametrize("inner", ["pi", "di"])
def test_exported_rc_set_inner_matches_the_python_change(inner: str, tmp_path: Path) -> None:
    """RC's inner law live (the rc_controller node's inner gains): a change half-way through a learning run
    is the kernel's inner.set_params then refresh_inner (the W_a copy rebuilt and restarted); the C u follows
    the Python one; a negative k_i is refused by both."""
    import dataclasses

    from nanopos_plant.models.samples import ReferenceSample, StageSample
    from nanopos_plant.models.trajectories import ModifiedTriangle

    period = 0.005
    values = {**default_values("rc"), "inner": inner, "reference_period_s": period, "max_period_s": 0.01}
    if inner == "di":  # DI's fields only, with Table 4.2's k_i scaled down (DI has no proportional term)
        values = {k: v for k, v in values.items() if k not in ("proportional_gain", "filter_order",
                                                                 "reference_filter")}
        values["integral_gain"] = 6e9
    law, info = build_law("rc", values)
    fs = info.sample_rate_hz
    n = int(6 * period * fs)
    inputs, _ = closed_loop_run(law, info, n, ModifiedTriangle(1 * UM, 1 / period, fs))
    switch = n // 2
    change = {"integral_gain": 0.7 * law.inner.params.integral_gain, "filter_cutoff_hz": 800.0}
    if inner == "pi":
        change["proportional_gain"] = 1.3 * law.inner.params.proportional_gain
    replay, _ = build_law("rc", values)
    u_py = []
    for k, (r, y) in enumerate(inputs):
        if k == switch:
            with pytest.raises(ValueError, match="integral_gain must be"):
                replay.inner.set_params(dataclasses.replace(replay.inner.params, integral_gain=-1.0))
            replay.inner.set_params(dataclasses.replace(replay.inner.params, **change))
            replay.refresh_inner()  # RepetitiveLoop.set_params
        u_py.append(replay.step(ReferenceSample(float(r)), StageSample(float(y))))
    where = tmp_path / inner
    compile_export(export_c(law, info), where)
    good = " ".join(f"good.{k} = {v!r};" for k, v in change.items())
    (where / "driver.c").write_text(RC_INNER_DRIVER.replace("SWITCH", str(switch)).replace("GOOD_EDITS", good),
                                    encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "driver", "driver.c", "nanopos_rc.c"], cwd=where, check=True,
                   capture_output=True)
    text = "\n".join(f"{float(r)!r} {float(y)!r}" for r, y in inputs) + "\n"
    out = subprocess.run([str(where / "driver")], input=text, capture_output=True, text=True, check=True,
                         timeout=60).stdout.splitlines()
    assert out[switch] == "refused: integral_gain is below its minimum 0 V/(m s)"
    u_c = np.array([float(v) for v in out if not v.startswith("refused: ")])
    assert _relative(u_c, np.array(u_py)) <= DOUBLE_REL
    unchanged = run_program(compile_export(export_c(law, info), tmp_path / f"{inner}_0"), inputs)
    assert _relative(unchanged[switch + 1:], np.array(u_py)[switch + 1:]) > 1e-4  # the change shows


def test_rc_inner_ranges_are_the_rc_controller_nodes() -> None:
    from nanopos_control.export.lti_live import live_spec
    from nanopos_control.nodes.rc_controller_node import DI_DOCS, PI_DOCS

    for inner, docs in (("pi", PI_DOCS), ("di", DI_DOCS)):
        law, _ = build_law(inner, default_values(inner))
        spec = live_spec(inner, law)
        assert spec is not None
        for f in spec.fields:
            assert docs[f.name][1:4] == (f.unit, f.minimum, f.maximum), (inner, f.name)
