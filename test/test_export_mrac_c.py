"""The C export of the chapter-6 MRAC (issue 25 item 2) against its Python kernel. Here, not beside the
other exports' tests in src/nanopos_control/test: the MRAC kernel is nanopos_ident's, which depends on
nanopos_control (a test there importing it would make a package cycle). The compile/run helpers are
test_export_c's."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "nanopos_control" / "test"))
from test_export_c import (  # noqa: E402
    CFLAGS,
    DOUBLE_REL,
    FLOAT_REL,
    UM,
    _cc,
    _export_and_run,
    _relative,
    compile_export,
)

from nanopos_control.export import build_law, default_values, export_c  # noqa: E402
from nanopos_plant.loop import ClosedLoop  # noqa: E402
from nanopos_plant.models.stage import SimulatedStage  # noqa: E402


def test_bad_mrac_parameters_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="mrac needs theta0, bounds_lower, bounds_upper"):
        build_law("mrac", {})


@pytest.mark.parametrize("precision, bound", [("double", DOUBLE_REL), ("float", FLOAT_REL)])
def test_exported_mrac_on_the_common_closed_loop_run(precision: str, bound: float, tmp_path: Path) -> None:
    # the run every exported law is checked on (test_export_c: 2500 samples of the stepped reference)
    u_c, u_python = _export_and_run("mrac", precision, tmp_path)
    assert _relative(u_c, u_python) <= bound


# -- the MRAC of chapter 6 (issue 25 item 2) -------------------------------------------------------------
MRAC_FRAME = 1000  # samples per frame (chapter6.FRAME): update_controller at every frame boundary, as the node
MRAC_FRAMES = 10  # 0.25 s at 40 kHz: 10 frames, 260 maps θ_p → θ̄_c
# Double: the C does the kernel's arithmetic in the kernel's order, except where numpy/LAPACK choose theirs
# (the bank's 13×13 product, the 13×13 solve of (E.6), the 3×3 eigenvalues of the stiffness check); those
# last-bit differences enter the adaptive law, whose forgetting (κ_f = 2/s) and the map's smoothness keep
# them from growing: observed max |Δu| / max |u| 9.4e-14 over 10 frames and flat (9.7e-14) over 40 frames
# (1 s, 1040 maps). The 1e-12 (10x the observed, no growth seen) is the bound.
MRAC_DOUBLE_REL = 1e-12
# Float: the adaptive law integrates in float; the difference grows slowly with the run (observed 3.4e-5
# after 10 frames, 5.2e-5 after 40). Bound 2e-4 for the 10-frame run (6x).
MRAC_FLOAT_REL = 2e-4

MRAC_DRIVER = r"""
#include <stdio.h>
#include "nanopos_mrac.h"

int main(void)
{
    static nanopos_mrac_state s;
    nanopos_mrac_params good, bad;
    double r, y;
    long k = 0;
    const char *why;
    nanopos_mrac_init(&s);
    good = s.p;
    GOOD_EDITS
    bad = good;
    BAD_EDITS
    while (scanf("%lf %lf", &r, &y) == 2) {
        if (k == SWITCH) {
            why = nanopos_mrac_set_params(&s, &bad);
            printf("refused: %s\n", why ? why : "(accepted)");
            why = nanopos_mrac_set_params(&s, &good);
            if (why) {
                fprintf(stderr, "%s\n", why);
                return 1;
            }
        }
        printf("%.17g\n", (double)nanopos_mrac_step(&s, (nanopos_mrac_real)r, (nanopos_mrac_real)y));
        if (++k % FRAME == 0) {
            (void)nanopos_mrac_update_controller(&s, &why);
        }
    }
    printf("theta %.17g %.17g %.17g %ld %ld\n", (double)s.theta_used[0], (double)s.theta_used[1],
           (double)s.theta_used[2], s.updates, s.rejected_updates);
    return 0;
}
"""


def _mrac_run(law: Any, info: Any, frames: int = MRAC_FRAMES, change: Any = None,
              switch_frame: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """(inputs [r, y], u) of the MRAC on the Table 6.1 stage with payload (its node's default plant), a
    3 µm 50 Hz triangle (fig. 6.8's), update_controller at every frame boundary; `change` (MracParams)
    applied by set_params at the start of frame `switch_frame`."""
    from nanopos_plant.models.trajectories import ModifiedTriangle

    stage = SimulatedStage(info.preset, seed=3)
    stage.apply_requirements(info.stage_requirements)
    fs = stage.sample_rate_hz
    loop = ClosedLoop(stage, ModifiedTriangle(3 * UM, 50.0, fs, linear_fraction=1.0), compiled=False,
                      feedback=[law], frame_size=MRAC_FRAME)
    rs, ys, us = [], [], []
    for i in range(frames):
        if i == switch_frame:
            law.set_params(change)
        frame = loop.run_frame()
        law.update_controller()
        rs.append(frame.r)
        ys.append(frame.displacement)
        us.append(frame.u)
    return np.column_stack([np.concatenate(rs), np.concatenate(ys)]), np.concatenate(us)


def _run_mrac_driver(law: Any, info: Any, precision: str, where: Path, inputs: np.ndarray, good: str = "",
                     bad: str = "", switch: int = -1) -> tuple[list[str], np.ndarray, list[str]]:
    compile_export(export_c(law, info, precision), where)
    driver = (MRAC_DRIVER.replace("GOOD_EDITS", good).replace("BAD_EDITS", bad).replace("SWITCH", str(switch))
              .replace("FRAME", str(MRAC_FRAME)))
    (where / "driver.c").write_text(driver, encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "driver", "driver.c", "nanopos_mrac.c", "-lm"], cwd=where, check=True,
                   capture_output=True)
    text = "\n".join(f"{float(r)!r} {float(y)!r}" for r, y in inputs) + "\n"
    out = subprocess.run([str(where / "driver")], input=text, capture_output=True, text=True, check=True,
                         timeout=60).stdout.splitlines()
    refused = [line[len("refused: "):] for line in out if line.startswith("refused: ")]
    theta = next(line for line in out if line.startswith("theta ")).split()[1:]
    u = np.array([float(line) for line in out if not line.startswith(("refused: ", "theta "))])
    return refused, u, theta


@pytest.mark.parametrize("precision", ["double", "float"])
def test_exported_mrac_matches_the_python_kernel_while_it_adapts(precision: str, tmp_path: Path) -> None:
    """Chapter 6's MRAC on its stage: the adaptive law moves θ_p (b_0 from the no-payload value towards
    the payload's), 260 maps θ_p → θ̄_c run; the C u follows the Python kernel's, and so does θ_p in use."""
    law, info = build_law("mrac", default_values("mrac"))
    inputs, u_python = _mrac_run(law, info)
    status = law.status
    assert status.level == "ok" and status.updates == MRAC_FRAMES * (MRAC_FRAME // 40 + 1)
    theta_py = law.controller_theta_p
    assert abs(theta_py[0] / law.params.theta0[0] - 1) > 0.1  # it adapted: b_0 moved by > 10 %
    assert 1.0 < np.max(np.abs(u_python)) < 110.0
    _, u_c, theta_c = _run_mrac_driver(law, info, precision, tmp_path / precision, inputs)
    bound = MRAC_DOUBLE_REL if precision == "double" else MRAC_FLOAT_REL
    assert _relative(u_c, u_python) <= bound
    assert int(theta_c[3]) == status.updates and int(theta_c[4]) == 0
    np.testing.assert_allclose([float(v) for v in theta_c[:3]], theta_py, rtol=1e3 * bound)


def test_exported_mrac_set_params_matches_the_python_change(tmp_path: Path) -> None:
    """A live change of the adaptive law's tuning at a frame boundary (Γ, κ_f, the update interval) gives
    the Python kernel's u with the same set_params; a refused κ_f keeps everything."""
    import dataclasses

    from nanopos_ident.laws.mrac_settings import MracSettings

    values = default_values("mrac")
    law, info = build_law("mrac", values)
    switch_frame = 4
    new_settings = MracSettings(**{**values, "adaptive_gain_thesis": (1e7, 100.0, 2e7), "forgetting_factor": 4.0,
                                   "controller_update_samples": 25})
    with pytest.raises(ValueError, match="forgetting_factor"):
        law.set_params(dataclasses.replace(new_settings, forgetting_factor=-1.0).mrac_params())
    inputs, u_python = _mrac_run(law, info, 8, new_settings.mrac_params(), switch_frame)
    replay_law, _ = build_law("mrac", values)
    refused, u_c, _ = _run_mrac_driver(
        replay_law, info, "double", tmp_path / "set", inputs,
        "good.adaptive_gain_thesis[0] = 1e7; good.adaptive_gain_thesis[1] = 100.0; "
        "good.adaptive_gain_thesis[2] = 2e7; good.forgetting_factor = 4.0; good.controller_update_samples = 25;",
        "bad.forgetting_factor = -1.0;", switch_frame * MRAC_FRAME)
    assert refused == ["forgetting_factor is below its minimum 0 1/s"]
    assert _relative(u_c, u_python) <= MRAC_DOUBLE_REL
    unchanged_law, _ = build_law("mrac", values)
    _, u_unchanged, _ = _run_mrac_driver(unchanged_law, info, "double", tmp_path / "unchanged", inputs)
    assert _relative(u_unchanged, u_python) > 1e-6  # the change shows


MRAC_CHECK_DRIVER = r"""
#include <stdio.h>
#include "nanopos_mrac.h"

int main(void)
{
    nanopos_mrac_params p;
    int field, index;
    double value;
    const char *why;
    while (scanf("%d %d %lf", &field, &index, &value) == 3) {
        p = nanopos_mrac_exported_params;
        switch (field) {
        case 0: p.adaptive_gain_thesis[index] = value; break;
        case 1: p.forgetting_factor = value; break;
        case 2: p.alpha0 = value; break;
        case 3: p.bounds_lower[index] = value; break;
        case 4: p.bounds_upper[index] = value; break;
        case 5: p.controller_update_samples = (long)value; break;
        case 6: p.command_limit_v = value; break;
        case 7: p.max_estimate_rate = value; break;
        default: return 2;
        }
        why = nanopos_mrac_check_params(&p);
        printf("%s\n", why ? why : "(accepted)");
    }
    return 0;
}
"""


def test_exported_mrac_refuses_what_the_node_refuses(tmp_path: Path) -> None:
    """The live MRAC fields against bad values: C refuses exactly what the mrac_controller node refuses
    (its descriptor ranges, then MracSettings.mrac_params()), naming the same field."""
    import dataclasses
    import math

    from nanopos_ident.laws.mrac_settings import MracSettings
    from nanopos_ident.nodes.mrac_controller_node import BINDING
    from nanopos_plant.nodes.common import check_value, specs_from_dataclass

    values = default_values("mrac")
    law, info = build_law("mrac", values)
    settings = MracSettings(**values)
    specs = {s.name: s for s in specs_from_dataclass(MracSettings, BINDING.docs, settings)}
    where = tmp_path / "mrac"
    compile_export(export_c(law, info), where)
    (where / "check.c").write_text(MRAC_CHECK_DRIVER, encoding="ascii")
    subprocess.run([_cc(), *CFLAGS, "-o", "check", "check.c", "nanopos_mrac.c", "-lm"], cwd=where, check=True,
                   capture_output=True)
    fields = ["adaptive_gain_thesis", "forgetting_factor", "alpha0", "bounds_lower", "bounds_upper",
              "controller_update_samples", "command_limit_v", "max_estimate_rate"]
    trials = []
    for f, field in enumerate(fields):
        indices = range(3) if isinstance(values[field], tuple) else [0]
        exported = values[field]
        for i in indices:
            base = exported[i] if isinstance(exported, tuple) else exported
            bad = [-1.0, 0.0, math.inf, math.nan, 1e7, 1e10, 2.0 * float(base), 0.5 * float(base)]
            if field == "controller_update_samples":
                bad = [-1.0, 0.0, 1e8, 25.0]
            trials += [(f, field, i, v) for v in bad]
    text = "\n".join(f"{f} {i} {v!r}" for f, _, i, v in trials) + "\n"
    out = subprocess.run([str(where / "check")], input=text, capture_output=True, text=True, check=True,
                         timeout=30).stdout.splitlines()
    assert len(out) == len(trials)
    refused = 0
    for (_, field, i, value), c_reason in zip(trials, out, strict=True):
        given = values[field]
        new = tuple(value if j == i else v for j, v in enumerate(given)) if isinstance(given, tuple) else \
            (int(value) if field == "controller_update_samples" else value)
        try:
            check_value(specs[field], list(new) if isinstance(new, tuple) else new)
            dataclasses.replace(settings, **{field: new}).mrac_params()
            node = None
        except ValueError as error:
            node = str(error)
        if node is None:
            assert c_reason == "(accepted)", f"{field}[{i}] = {value}: C refused ({c_reason}), the node accepts"
        else:
            refused += 1
            assert c_reason != "(accepted)", f"{field}[{i}] = {value}: the node refuses ({node}), C accepts"
            assert c_reason.split()[0].split("[")[0] == node.split()[0].split("[")[0], (field, value, node, c_reason)
    assert refused >= len(trials) // 3


@pytest.mark.parametrize("changes", [{"adaptive": False}, {"command_limit_v": 8.0}],
                         ids=["fixed_parameters", "recovery"])
def test_exported_mrac_fixed_mode_and_recovery_match_the_python_kernel(changes: dict, tmp_path: Path) -> None:
    """The fixed-parameter MRC at θ_p(0) (adaptive false), and a command limit the loop crosses (8 V against
    the triangle's ~20 V: the command is held, law and adaptive law restart from θ_p(0), as `_recover`)."""
    law, info = build_law("mrac", {**default_values("mrac"), **changes})
    inputs, u_python = _mrac_run(law, info, 3)
    status = law.status
    if "command_limit_v" in changes:
        # seen: ~2300 held samples, the estimate projected to its bounds (153 samples) and 6 refused maps
        assert status.level == "error" and "diverged" in status.reason
        assert np.sum(np.diff(u_python) == 0.0) > 100 and np.max(np.abs(u_python)) <= changes["command_limit_v"]
        assert status.projected_samples > 0 and status.rejected_updates > 0
    else:
        assert status.updates == 0 and np.all(law.controller_theta_p == np.asarray(law.params.theta0))
    _, u_c, theta_c = _run_mrac_driver(law, info, "double", tmp_path / "run", inputs)
    assert _relative(u_c, u_python) <= MRAC_DOUBLE_REL
    assert (int(theta_c[3]), int(theta_c[4])) == (status.updates, status.rejected_updates)


def test_mrac_ranges_are_the_mrac_controller_nodes() -> None:
    from nanopos_control.export.mrac_c import RANGES
    from nanopos_ident.nodes.mrac_controller_node import BINDING

    for field, unit, minimum, maximum in RANGES:
        assert BINDING.docs[field][1:4] == (unit, minimum, maximum), field
