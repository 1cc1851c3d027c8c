"""Peak memory of a long composed run: 60 s simulated at 100 kHz (6 000 000 samples) through
ClosedLoop.run_frame in frames of 100 samples, each frame dropped after use as a node drops it
after publishing. The resident set size is sampled every simulated second; after the first second
(imports, numba, first allocations) it must stay flat.

Loop: the Table 3.1 stage with Coleman-Hodgdon hysteresis, sensor noise, DS1103 quantisation and
both filters under DI (Table 3.6), the fused compiled frame (the same loop as loop_throughput.py).
"""
from __future__ import annotations

import pathlib
import resource
import sys
import time

for _pkg in sorted((pathlib.Path(__file__).resolve().parents[1] / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from loop_throughput import FS, make_loop  # noqa: E402

SECONDS = 60
FRAME = 100
GROWTH_LIMIT_MB = 2.0  # flat: allocator noise of a few pages, no per-frame accumulation


def rss_mb() -> float:
    """Current resident set size, MB (psutil if installed, else /proc/self/statm)."""
    try:
        import psutil

        return float(psutil.Process().memory_info().rss) / 2**20
    except ImportError:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * resource.getpagesize() / 2**20


def peak_mb() -> float:
    """Peak resident set size of this process so far, MB (getrusage ru_maxrss is in kB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    loop = make_loop("DI", frame_size=FRAME)
    per_second = int(FS) // FRAME
    print(f"{SECONDS} s simulated = {SECONDS * int(FS):,} samples in frames of {FRAME}; compiled path: "
          f"{loop.compiled_unsupported_reason() is None}")
    start = time.perf_counter()
    series: list[tuple[float, float]] = []
    worst_error = 0.0
    for _second in range(SECONDS):
        for _ in range(per_second):
            frame = loop.run_frame()
            worst_error = max(worst_error, float(abs(frame.error).max()))  # use it, then drop it
            del frame
        series.append((rss_mb(), peak_mb()))
    print("RSS (MB) at the end of each simulated second:")
    for row in range(0, SECONDS, 10):
        print(f"  s {row + 1:2d}-{row + 10:2d}: " + " ".join(f"{rss:7.2f}" for rss, _ in series[row:row + 10]))
    growth_rss = series[-1][0] - series[0][0]
    growth_peak = series[-1][1] - series[0][1]
    wall = time.perf_counter() - start
    print(f"RSS after second 1: {series[0][0]:.1f} MB, at second {SECONDS}: {series[-1][0]:.1f} MB "
          f"(growth {growth_rss:+.2f} MB); peak growth after second 1: {growth_peak:+.2f} MB")
    print(f"wall time {wall:.1f} s ({SECONDS * FS / wall:,.0f} samples/s); max |r - w| {worst_error * 1e9:.1f} nm")
    ok = growth_peak <= GROWTH_LIMIT_MB and growth_rss <= GROWTH_LIMIT_MB
    print(f"{'PASS' if ok else 'FAIL'}  memory flat after second 1 (growth <= {GROWTH_LIMIT_MB} MB)")


if __name__ == "__main__":
    main()
