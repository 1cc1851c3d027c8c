"""bench/scheme_throughput.py (issue 21 item 2) runs end to end on a tiny duration: its table has a
row per scheme with the four measurements, the PASS/FAIL lines of the three targets, the path and
start-up lines; and its reference loop (c) computes the same numbers as ClosedLoop.run (a).
Speeds are not checked (a shared machine). Real processes: the bench starts the composed ROS loop
in its own private domain (nanopos_tools.testing.RosTestSession) and stops it."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench" / "scheme_throughput.py"
# a compiled LTI law with a reference (di), a Python-path law without one (rc), a node port (mrac)
# and the identifier beside a loop (ident): every branch of the bench's measuring code
SCHEMES = {"di": "DI", "rc": "PI + RC", "mrac": "MRAC", "ident": "DI + id."}
CHECK_SAMPLES = 1000
# (c) vs (a): the same operations on the same numbers; only the order of a few floating-point sums
# differs (the stage's matrix-vector products: numpy or the fused kernel against the reference's
# loops), ~1e-16 relative each, and the stable loop does not amplify them over 1000 samples (seen:
# 2e-15 to 7e-15). 1e-9 leaves that room; a wrong noise draw, a missing term or a sample shift gives
# differences of 1e-3 and more.
TOLERANCE = 1e-9


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], dict]:
    out = tmp_path_factory.mktemp("scheme_bench") / "results.json"
    # the bench starts the installed nodes: run it with env.sh sourced (whether or not this shell was)
    command = ["bash", "-c", f'source "{ROOT / "env.sh"}" > /dev/null && exec "$0" "$@"', sys.executable,
               str(BENCH), "--quick", "--schemes", ",".join(SCHEMES),
               "--check-samples", str(CHECK_SAMPLES), "--window-s", "0.5", "--seconds", "0.02",
               "--json", str(out)]
    # a loaded 2-core machine: a ROS loop process alone took 20 s to start in this session
    result = subprocess.run(command, capture_output=True, text=True, timeout=900, cwd=ROOT)
    # 0: everything measured (the targets' PASS/FAIL are in the output; without --strict they do not
    # set the exit code)
    assert result.returncode == 0, f"bench failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
    return result, json.loads(out.read_text())


def test_table_has_every_scheme_and_measurement(bench_run: tuple[subprocess.CompletedProcess[str], dict]) -> None:
    result, _ = bench_run
    lines = result.stdout.splitlines()
    header = next(line for line in lines if line.startswith("scheme"))
    for column in ("(a) ClosedLoop", "(b) ROS loop", "(c) reference", "(d) Python", "b/a", "a/c", "b x RT"):
        assert column in header
    for label in SCHEMES.values():
        # label, fs in kHz, the path (a) ran, then (a) (b) (c) (d) as numbers or n/a, and the three ratios
        rows = [line for line in lines if re.match(rf"{re.escape(label)}\s+\d+\s+(compiled|Python)\s", line)]
        assert len(rows) == 1, f"no (or more than one) table row for {label}:\n{result.stdout}"
        fields = rows[0][len(label):].split()
        assert len(fields) == 2 + 4 + 3, rows[0]
        assert all(re.fullmatch(r"[\d,.]+|n/a", f) for f in fields[2:]), rows[0]
        verdicts = [line for line in lines if re.match(rf"(PASS|FAIL)  {re.escape(label)}: ", line)]
        assert len(verdicts) == 3, f"{label}: expected the three targets' lines, got {verdicts}"
        assert any(line.startswith(f"{label}: nodes ") and "compiled_unsupported_reason()" in line for line in lines)
        assert any("ROS start-up: process start" in line for line in lines)
    assert sum(1 for line in lines if "ROS start-up: process start" in line) == len(SCHEMES)


def test_measurements_are_there(bench_run: tuple[subprocess.CompletedProcess[str], dict]) -> None:
    _, data = bench_run
    results = {r["key"]: r for r in data["results"]}
    assert set(results) == set(SCHEMES)
    for key, r in results.items():
        for name in ("rate_a", "rate_b", "rate_d"):
            assert math.isfinite(r[name]) and r[name] > 0, f"{key}: {name} = {r[name]}"
        assert r["ros_error"] is None, f"{key}: {r['ros_error']}"
        assert r["startup"]["first_statistics_s"] > 0
    assert results["di"]["compiled"] and results["di"]["reason"] is None
    assert {"di": 100e3, "rc": 100e3, "mrac": 40e3, "ident": 10e3} == {k: r["fs"] for k, r in results.items()}


def test_reference_equals_closed_loop(bench_run: tuple[subprocess.CompletedProcess[str], dict]) -> None:
    _, data = bench_run
    with_reference = [r for r in data["results"] if r["ref_reason"] is None]
    assert {r["key"] for r in with_reference} >= {"di", "ident"}  # LTI laws have compiled forms on main
    for r in with_reference:
        assert r["check_samples"] == CHECK_SAMPLES
        assert r["max_rel_diff"] < TOLERANCE, f"{r['key']}: reference differs from ClosedLoop by {r['max_rel_diff']}"
        assert math.isfinite(r["rate_c"]) and r["rate_c"] > 0
    for r in data["results"]:
        if r["ref_reason"] is not None:  # said why, not silently left out
            assert "compiled_form" in r["ref_reason"] or "reference loop" in r["ref_reason"]


@pytest.mark.parametrize(("slot", "delay"), [("feedforward", 0), ("feedback", 1)])
def test_reference_loop_slots_and_delay(slot: str, delay: int) -> None:
    """bench/reference_loop.py's branches the shipped schemes do not all reach on every branch: a law
    in the feed-forward slot (HC + PI's compensator) and the one-sample computational delay; each
    against ClosedLoop.run of an identical loop from k = 0 (no ROS)."""
    sys.path.insert(0, str(ROOT / "bench"))
    import loop_throughput
    from reference_loop import OUT_ROWS, SchemeReference

    from nanopos_plant.loop import ClosedLoop

    def loop() -> ClosedLoop:
        base = loop_throughput.make_loop("DI")  # Table 3.1 stage with hysteresis, DI of Table 3.6
        return ClosedLoop(base.stage, base.trajectory, computational_delay=delay, **{slot: base.feedback})

    under, twin = loop(), loop()
    reference = SchemeReference(twin.stage, twin.trajectory, twin.feedforward, twin.feedback, delay, 3000)
    out, _ = reference.run()
    record = under.run(3000)
    assert under.last_frame_compiled
    for name in ("u_ff", "u", "u_dac", "displacement", "applied_voltage"):
        expected = getattr(record, name)
        scale = max(float(np.max(np.abs(expected))), 1e-300)
        assert float(np.max(np.abs(out[OUT_ROWS.index(name)] - expected))) / scale < TOLERANCE, name
    if slot == "feedback":
        assert not np.any(out[OUT_ROWS.index("u_ff")])  # the empty slot gives u_ff = 0
