"""Every scheme of the thesis, built by its nodes from the parameter file `nanopos experiment run`
writes (bench/scheme_throughput.py's schemes: DI, PI, PI², PI + RC, hysteresis compensation + PI,
MRAC, DI + identifier), runs the fused compiled frame in the composed loop's ClosedLoop, through the
laws' ports (issue 21 item 1), and gives the numbers of its Python per-sample path. In-process rclpy
nodes, no DDS traffic between processes."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import scheme_throughput  # noqa: E402

pytestmark = pytest.mark.ros
FRAMES = 4
# Same operations on the same numbers: only the order of a few sums differs between the fused frame
# and the Python path (~1e-16 relative each, seen up to ~1e-13 after MRAC's LU against LAPACK); 1e-9
# leaves room and still catches a missing term, a wrong state or a sample shift (>= 1e-4).
TOLERANCE = 1e-9


@pytest.mark.parametrize("scheme", scheme_throughput.SCHEMES, ids=[s.key for s in scheme_throughput.SCHEMES])
def test_scheme_runs_compiled_with_the_python_numbers(scheme, tmp_path) -> None:
    params, _, run = scheme_throughput.parameter_file(scheme, tmp_path)
    names = ["stage", "trajectory", *run.nodes]
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params), "--log-level", "warn",
                     "--disable-rosout-logs"])
    try:
        fused, python = scheme_throughput.Kernels(names), scheme_throughput.Kernels(names)
        try:
            python.loop.compiled = False
            assert fused.loop.compiled_unsupported_reason() is None, fused.loop.compiled_unsupported_reason()
            n = FRAMES * fused.loop.frame_size
            a, b = fused.record(n), python.record(n)
            assert fused.loop.last_frame_compiled and not python.loop.last_frame_compiled
            for name in ("u", "u_ff", "u_dac", "displacement", "applied_voltage", "true_displacement"):
                x, y = getattr(a, name), getattr(b, name)
                scale = max(float(np.max(np.abs(y))), 1e-300)
                assert float(np.max(np.abs(x - y))) <= TOLERANCE * scale, (scheme.key, name)
        finally:
            fused.destroy()
            python.destroy()
    finally:
        rclpy.shutdown()
