"""Speed-up of `nanopos sweep` from one to two Dask workers, measured side by side in one run (issue #15).

The sweep: MRC with the Table 6.2 tuning, designed on the Table 6.1 model without payload, over
payload 0-40 g x actuator gain x0.4-x1.6 (frequency domain, §3.3 measures: 24 points), on a local
cluster (127.0.0.1, one single-threaded process per worker). For each cluster size the workers are
warmed up first (imports, one point each), then the whole sweep runs into an empty output folder,
so the timing is the evaluation and the scheduling, not the start-up. The two runs must give the
same table. The machine has 2 shared cores: the ideal ratio is 2, other load on the cores lowers it.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import tempfile
import time

for _pkg in sorted((pathlib.Path(__file__).resolve().parents[1] / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

from nanopos_tools.sweep import local_cluster, parse_sweep, run_sweep  # noqa: E402
from nanopos_tools.sweeps.point import evaluate_point  # noqa: E402

SWEEP = {
    "name": "bench_mrc_payload_gain",
    "analysis": "frequency",
    "stage": {"preset": "table_6_1_no_payload"},
    "controller": {
        "scheme": "mrc",
        "params": {
            "filter_cutoff_hz": 1100.0,
            "reference_model_cutoff_hz": 900.0,
            "observer_cutoff_hz": 900.0,
        },
    },
    "grid": {
        "stage.payload_kg": {"start": 0.0, "stop": 0.04, "num": 6},
        "stage.gain_scale": [0.4, 0.8, 1.2, 1.6],
    },
}


def timed_run(n_workers: int) -> tuple[float, float, list[dict[str, object]]]:
    """(wall seconds, sum of the points' own seconds, metrics) of the sweep on `n_workers`."""
    from distributed import Client

    sweep = parse_sweep(SWEEP)
    cluster = local_cluster(n_workers)
    client = Client(cluster)
    try:
        warm = sweep.points()[0].spec
        for address in client.scheduler_info()["workers"]:
            client.submit(evaluate_point, warm, workers=[address], pure=False).result()
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            run = run_sweep(sweep, folder, client=client, plots=False)
            seconds = time.perf_counter() - start
        if run.failed:
            raise SystemExit(f"{run.failed} points failed: {[r['error'] for r in run.rows if r['error']]}")
        busy = sum(float(r["seconds"]) for r in run.rows)
        return seconds, busy, [r["metrics"] for r in run.rows]
    finally:
        client.close()
        cluster.close()


def main() -> None:
    n_points = parse_sweep(SWEEP).n_points
    load = os.getloadavg()[0]
    t1, b1, m1 = timed_run(1)
    t2, b2, m2 = timed_run(2)
    load = max(load, os.getloadavg()[0])
    if json.dumps(m1) != json.dumps(m2):  # as text, so the nan bandwidth of an unstable loop compares equal
        raise SystemExit("one and two workers gave different tables")
    print(f"sweep of {n_points} frequency-domain points (MRC, payload x gain), warmed-up local cluster:")
    for n, t, b in ((1, t1, b1), (2, t2, b2)):
        print(
            f"  {n} worker{'s' if n > 1 else ' '}: {t:6.2f} s wall ({t / n_points * 1e3:.0f} ms/point), "
            f"points busy {b / t:.2f} workers on average"
        )
    print(
        f"  speed-up 1 -> 2 workers: {t1 / t2:.2f}x (ideal 2 on the 2 shared cores; 1-min load average "
        f"{load:.1f} during the run); tables identical"
    )


if __name__ == "__main__":
    main()
