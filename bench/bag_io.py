"""Bag I/O benchmark (issue 12, item 7), every number measured in this one run:

1. recorder: the highest frame rate (3 frame topics of 100 samples: reference, measurement,
   actuation) that the recorder keeps with zero loss, as a ratio to the suite's 1 kHz, beside the
   rate the test publisher actually reached;
2. analysis throughput in MB/s of bag on disk: our reader (decode + concatenate), the whole
   analysis without and with figures/report, each as a ratio to a raw `mcap` read of the same bag.

Run: `source env.sh && python bench/bag_io.py [--quick]`.
"""
from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src" / "nanopos_tools"))

from nanopos_tools.analysis import analyze_bag  # noqa: E402
from nanopos_tools.bags import bag_info, read_topics  # noqa: E402
from nanopos_tools.bags.synthetic import write_synthetic_bag  # noqa: E402
from nanopos_tools.testing import RosTestSession  # noqa: E402

PUBLISHER = ROOT / "src" / "nanopos_tools" / "test" / "frame_publisher.py"
FRAME_TOPICS = ["/x/reference", "/x/measurement", "/x/actuation"]


def record_at(rate_hz: float, seconds: float, work: Path) -> tuple[bool, float, dict[str, int], dict[str, int]]:
    """One recording at `rate_hz` frames/s per topic: (lossless, achieved rate, published, recorded)."""
    session = RosTestSession()
    # a domain of its own, away from the tests' range: other runs on this machine must not add to the counts
    session.domain_id = random.Random().randint(200, 232)
    session.env["ROS_DOMAIN_ID"] = str(session.domain_id)
    output = work / f"rec_{int(rate_hz)}"
    try:
        recorder = session.start([sys.executable, "-m", "nanopos_tools.cli.main", "bag", "record", *FRAME_TOPICS,
                                  "-o", str(output)], name="recorder")
        if not recorder.wait_for_output("recording to", 30):
            raise RuntimeError(recorder.output())
        frames = int(rate_hz * seconds)
        publisher = session.start([sys.executable, str(PUBLISHER), "--frames", str(frames), "--rate-hz", str(rate_hz),
                                   "--depth", "1000", "--linger-s", "30"], name="publisher")
        summary = None
        deadline = time.monotonic() + 120
        while summary is None and time.monotonic() < deadline and publisher.alive():
            for line in publisher.output().splitlines():
                if line.startswith('{"published"'):
                    summary = json.loads(line)
            time.sleep(0.1)
        if summary is None:
            raise RuntimeError(publisher.output() + "\n--- recorder:\n" + recorder.output())
        expected = sum(summary["published"].values())
        drain = time.monotonic() + 20
        while time.monotonic() < drain:  # let the recorder catch up, then stop it cleanly
            try:
                if bag_info(output).message_count >= expected:
                    break
            except Exception:  # noqa: BLE001 - first chunk not on disk yet
                pass
            time.sleep(0.3)
        recorder.signal(signal.SIGINT)
        recorder.process.wait(timeout=30)
        recorded = {t.name: t.count for t in bag_info(output).topics}
        achieved = frames / summary["elapsed_s"]
        return recorded == summary["published"], achieved, summary["published"], recorded
    finally:
        session.close()
        shutil.rmtree(output, ignore_errors=True)


def raw_mcap_read(path: Path) -> int:
    from mcap.reader import make_reader

    total = 0
    for mcap_file in sorted(path.glob("*.mcap")):
        with open(mcap_file, "rb") as handle:
            for _schema, _channel, message in make_reader(handle).iter_messages():
                total += len(message.data)
    return total


def timed(function, repeat: int = 2) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="nanopos-bench-"))
    try:
        seconds = 1.5 if args.quick else 3.0
        print(f"== recorder: 3 frame topics x 100 samples, {seconds:g} s per rate, zero loss required")
        best = 0.0
        for rate in (1000.0, 2000.0, 4000.0) if not args.quick else (1000.0, 2000.0):
            ok, achieved, published, recorded = record_at(rate, seconds, work)
            print(f"  asked {rate:6.0f} frames/s/topic, publisher reached {achieved:6.0f}: "
                  f"{'no loss' if ok else 'LOSS ' + str({k: published[k] - recorded.get(k, 0) for k in published})}")
            if not ok:
                break
            best = max(best, achieved)
        print(f"  sustained with zero loss: {best:.0f} frames/s per topic ({3 * best:.0f} messages/s) = "
              f"{best / 1000:.2f} x the suite's 1 kHz")

        bag = work / "analysis_bag"
        write_synthetic_bag(bag, 2.0 if args.quick else 5.0)
        size_mb = sum(f.stat().st_size for f in bag.glob("*.mcap")) / 1e6
        print(f"== analysis of a {size_mb:.1f} MB synthetic bag (6 topics, 1 kHz frames)")
        t_raw = timed(lambda: raw_mcap_read(bag))
        t_read = timed(lambda: read_topics(bag))
        t_metrics = timed(lambda: analyze_bag(bag, figures_and_report=False))
        t_full = timed(lambda: analyze_bag(bag, out_dir=work / "out"), repeat=1)
        for label, seconds_taken in (("raw mcap read (mcap.reader)", t_raw), ("nanopos read_topics", t_read),
                                     ("analyze_bag, metrics only", t_metrics),
                                     ("analyze_bag, figures + HTML + JSON", t_full)):
            print(f"  {label:<36} {size_mb / seconds_taken:8.1f} MB/s   {t_raw / seconds_taken:5.2f} x raw mcap")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
