"""Seconds to tune each chapter-3 scheme on the Table 3.1 stage with nanopos_control.tuning
(the default grid + Nelder-Mead of (3.14)-(3.15), amplifier and sensor bandwidths included; MRC
by its own criterion); target < 10 s each. The thesis' tuned values (Tables 3.2-3.7) are printed
under each row for comparison.
"""
from __future__ import annotations

import pathlib
import sys

for _pkg in sorted((pathlib.Path(__file__).resolve().parents[1] / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

from nanopos_control.reproductions.chapter3 import SCHEME_OF_ROW, THESIS_PARAMS  # noqa: E402
from nanopos_control.tuning import get_scheme, scheme_names, tune  # noqa: E402

TARGET_S = 10.0


def main() -> None:
    print(f"{'scheme':9} {'section':8} {'seconds':>8} {'evals':>6} {'cost J':>9}  tuned values (SI)")
    results = []
    for name in scheme_names():
        res = tune(name, "table_3_1")
        values = ", ".join(f"{k}={v:.4g}" for k, v in res.values.items())
        print(f"{name:9} {get_scheme(name).thesis_section:8} {res.seconds:8.2f} {res.evaluations:6d} "
              f"{res.cost:9.4g}  {values}")
        row = {scheme: row for row, scheme in SCHEME_OF_ROW.items()}.get(name)
        if row is not None:  # Tables 3.2-3.7, for comparison only
            thesis = ", ".join(f"{k}={v:.4g}" for k, v in THESIS_PARAMS[row].items())
            print(f"{'':9} {'thesis':8} {'':8} {'':6} {'':9}  {thesis}")
        results.append((name, res.seconds))
    for name, seconds in results:
        print(f"{'PASS' if seconds < TARGET_S else 'FAIL'}  tune('{name}') in {seconds:.2f} s < {TARGET_S:g} s")


if __name__ == "__main__":
    main()
