"""Every run tells the truth (issue 20 items 1 and 6, issue 26 item 8): real `nanopos experiment run`s
of a few seconds, each made to end in one verdict - a low amplifier limit (saturated), a sensor
fault that engages the stage's guard and a fixed-parameter MRC on the wrong stage (diverged), a
killed loop process (failed), messages lost from a recorded run (data lost), a full disk (failed,
no traceback) - and the status, reason and exit code they give."""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from nanopos_tools.analysis.verdict import DATA_LOST, DIVERGED, FAILED, SATURATED, SEVERITY

pytestmark = pytest.mark.ros
DI = {"integral_gain": 6.68e10, "filter_cutoff_hz": 2150.0}  # Table 3.6 in SI units (the demo)


def experiment(tmp_path: Path, name: str, duration_s: float, stage: dict, runs: list[dict],
               events: list[dict] | None = None, trajectory: dict | None = None) -> Path:
    document = {"name": name, "duration_s": duration_s, "mode": "composed", "stage": stage,
                "trajectory": trajectory or {"trajectory": "modified_triangle", "frequency_hz": 80.0,
                                             "amplitude_m": 1.0e-6, "linear_fraction": 0.9},
                "runs": runs, "analysis": {"skip_s": 0.0}}
    if events:
        document["events"] = events
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def run_cli(ros_session, *args: str, timeout_s: float = 400.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", *args], env=ros_session.env,
                          capture_output=True, text=True, timeout=timeout_s)


def statuses(run: dict) -> list[str]:
    return [f["status"] for f in run["verdict"]["findings"]]


def check_status_is_the_worst_finding(run: dict) -> None:
    found = statuses(run)
    assert run["status"] == (max(found, key=SEVERITY.__getitem__) if found else "ok"), run["verdict"]


def test_low_amplifier_limit_is_saturated_and_lost_messages_are_data_lost(tmp_path, ros_session):
    # DI on the Table 3.1 stage: the 1 µm triangle needs ~28 V; the stage here stops at ±5 V
    path = experiment(tmp_path, "lowlimit", 0.05, {"preset": "table_3_1", "seed": 1, "amplifier_limit_v": 5.0},
                      [{"name": "di", "nodes": ["di_controller"], "parameters": {"di_controller": DI}}])
    result = run_cli(ros_session, "experiment", "run", str(path), "--bags", str(tmp_path), "--json",
                     "--allow", "saturated")
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    document = json.loads(result.stdout)
    run = document["runs"][0]
    check_status_is_the_worst_finding(run)
    assert SATURATED in statuses(run), run["verdict"]
    saturated = next(f for f in run["verdict"]["findings"] if f["status"] == SATURATED)
    assert "±5 V" in saturated["reason"] and saturated["counts"]["amplifier_saturations"] > 0
    # the analysis counted against the limit the run used (its parameters), not the 110 V default
    assert run["metrics"]["limits"]["amplifier_limit_v"] == 5.0
    assert run["metrics"]["control"]["limit_v"] == 5.0 and run["metrics"]["control"]["saturated_samples_whole_run"] > 0
    # --allow saturated: exit 0 exactly when nothing worse was found (e.g. the recorder lost nothing)
    assert result.returncode == (0 if run["status"] == SATURATED else 1), (run["verdict"], result.stderr[-2000:])
    summary = json.loads((Path(document["folder"]) / "summary.json").read_text())
    assert summary["runs"][0]["status"] == run["status"] and summary["status"] == run["status"]
    # loop statistics from the recorded data (item 6): simulated over wall time between the messages
    stats = run["metrics"]["loop_statistics"]
    assert stats["real_time_factor"] == pytest.approx(stats["simulated_s"] / stats["wall_s"], rel=1e-9)
    if "first_frame_compute_time_s" in stats:  # frame 1 (with the compile) apart from the mean of the others
        assert stats["frame_compute_time_frames"] == stats["frames"] - 1
    assert stats["frame_compute_time_max_s"] <= stats["frame_compute_time_max_whole_run_s"]

    # the same run with messages lost: every other /clock and the loop statistics of frames > 20
    bag = Path(run["bag"])
    lossy = tmp_path / "lossy"
    kept = drop_messages(bag, lossy, lambda topic, index: not (
        (topic == "/clock" and index % 2 == 1) or (topic == "/x/loop_statistics" and index >= 20)))
    shutil.copy(bag / "parameters.yaml", lossy / "parameters.yaml")
    analysed = run_cli(ros_session, "analyze", str(lossy), "--json", "--no-figures", timeout_s=120)
    assert analysed.returncode == 0, analysed.stderr[-2000:]
    metrics = json.loads(analysed.stdout)
    assert metrics["status"] in (DATA_LOST, DIVERGED, FAILED)  # data lost is worse than saturated
    lost = next(f for f in metrics["verdict"]["findings"] if f["status"] == DATA_LOST)
    # 0.05 s at 100 kHz in frames of 100: 50 of each expected, whatever the recorder had kept
    assert (lost["counts"]["/clock"]["received"], lost["counts"]["/clock"]["expected"]) == (kept["/clock"], 50)
    assert lost["counts"]["/x/loop_statistics"]["received"] == kept["/x/loop_statistics"] <= 20
    assert lost["counts"]["/x/loop_statistics"]["expected"] == 50
    assert f"/clock {kept['/clock']}/50 messages" in metrics["verdict"]["reason"]

    # a bag cut short (the recorder kept only the first 10 of 50 frames: seen once in CI as 0.02 s of
    # 0.2 s) with skip_s beyond its end is lost data with its counts, not a failed analysis
    from nanopos_tools.experiment import RunResult, _judge, load_experiment

    short = tmp_path / "short"
    drop_messages(bag, short, lambda topic, index: index < 10 or topic == "/diagnostics")
    shutil.copy(bag / "parameters.yaml", short / "parameters.yaml")
    exp = dataclasses.replace(load_experiment(path), skip_s=0.03)
    judged = RunResult("di", short, 0, 1.0, recorder_exit_code=0)
    said: list[str] = []
    log = "[INFO] [1.0] [loop]: duration 0.05 s reached at sample 5000\n"  # what the loop logged
    _judge(judged, short, exp, True, True, log, said.append, "[1/1] di")
    # (the first frames of this ±5 V run may also be judged diverged: worse than data lost, not failed)
    assert judged.status != FAILED and DATA_LOST in statuses({"verdict": judged.verdict}), judged.reason
    assert "analysis failed" not in judged.reason and "loop stopped" not in judged.reason
    assert "the bag ends at sample 1000 of 5000" in judged.reason
    assert "/clock 10/50 messages" in judged.reason
    assert any("tracking metrics" in item and "skip_s" in item for item in judged.verdict["not_checked"])


def drop_messages(source: Path, target: Path, keep) -> dict[str, int]:
    """A copy of a bag without the messages `keep(topic, index)` refuses; the counts kept per topic."""
    from nanopos_tools.bags import bag_info
    from nanopos_tools.bags import types as bag_types
    from nanopos_tools.bags.reader import iter_raw
    from nanopos_tools.bags.writer import BagWriter

    info = bag_info(source)
    store = bag_types.typestore()
    bag_types.ensure_types(store, [t.type for t in info.topics if t.type.startswith("nanopos_msgs/")])
    seen: dict[str, int] = {}
    kept: dict[str, int] = {}
    with BagWriter(target, store=store) as writer:
        for topic in info.topics:
            writer.add_topic(topic.name, topic.type)
        for message in iter_raw(source):
            index = seen.get(message.topic, 0)
            seen[message.topic] = index + 1
            if keep(message.topic, index):
                writer.write(message.topic, message.log_time_ns, message.data)
                kept[message.topic] = kept.get(message.topic, 0) + 1
    return kept


def test_a_sensor_fault_is_diverged_and_fails_the_exit_code(tmp_path, ros_session):
    path = experiment(tmp_path, "sensorfault", 0.05, {"preset": "table_3_1", "seed": 1},
                      [{"name": "di", "nodes": ["di_controller"], "parameters": {"di_controller": DI}}],
                      events=[{"at_s": 0.02, "event": "fault_sensor_nan"}])
    result = run_cli(ros_session, "experiment", "run", str(path), "--bags", str(tmp_path))
    assert result.returncode == 1, result.stdout + result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    summary = json.loads(next(tmp_path.glob("sensorfault-*/summary.json")).read_text())
    run = summary["runs"][0]
    check_status_is_the_worst_finding(run)
    assert run["status"] in (DIVERGED, FAILED), run["verdict"]
    diverged = next(f for f in run["verdict"]["findings"] if f["status"] == DIVERGED)
    # the fault applies at the frame boundary of t = 0.02 s, the guard rejects the first NaN reading
    assert re.search(r"safe state at sample 20\d\d", diverged["reason"]), diverged
    assert diverged["counts"]["rejected_samples"] > 0
    # the table says it too, with the reason
    assert "di: diverged" in result.stdout or "di: failed" in result.stdout, result.stdout


def test_a_diverging_fixed_parameter_mrc_is_not_ok(tmp_path, ros_session):
    # the MRC designed for a plant with a fifth of the stage's gain b0 (the closed-loop check is
    # off, as a user who knows better would set it): u bangs between the rails, 16 µm RMS error on
    # a 1.5 µm triangle in the kernel; the MRAC node's status must say so, not OK
    from nanopos_ident.laws.mrac_settings import mrac_defaults
    from nanopos_plant.models.presets import get_preset

    theta0 = list(mrac_defaults(get_preset("table_6_1_payload")).theta0)
    theta0[0] *= 0.2
    path = experiment(tmp_path, "mrcwrong", 0.1, {"preset": "table_6_1_payload", "seed": 1, "payload_on": False},
                      [{"name": "mrc", "nodes": ["mrac_controller"], "parameters": {"mrac_controller": {
                          "adaptive": False, "theta0": theta0, "check_stability": False,
                          "plant_preset": "table_6_1_no_payload"}}}],
                      trajectory={"trajectory": "modified_triangle", "frequency_hz": 50.0, "amplitude_m": 1.5e-6,
                                  "linear_fraction": 1.0})
    from nanopos_tools.bags import read_topics

    for _attempt in range(2):  # a second run only when the recorder caught no estimates (its start-up race)
        result = run_cli(ros_session, "experiment", "run", str(path), "--bags", str(tmp_path), "--json")
        assert result.returncode == 1, result.stderr[-2000:]
        run = json.loads(result.stdout)["runs"][0]
        assert run["status"] != "ok", run["verdict"]
        recorded = read_topics(run["bag"], ["/x/estimates"]) if Path(run["bag"]).is_dir() else {}
        if recorded.get("/x/estimates") is not None and recorded["/x/estimates"].count:
            break
    assert SATURATED in statuses(run), run["verdict"]
    estimates = recorded["/x/estimates"]
    last = estimates.scalars["status"][-1]
    assert last == 2, estimates.values["status_message"][-1]  # ParameterEstimates.STATUS_ERROR
    assert "loop not tracking" in estimates.values["status_message"][-1]


def _children_with(marker: str) -> list[int]:
    """Process ids whose command line contains `marker` (the run's own parameter file)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            if marker in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                found.append(int(entry.name))
    return found


def test_a_killed_node_is_failed(tmp_path, ros_session):
    path = experiment(tmp_path, "killed", 20.0, {"preset": "table_3_1", "seed": 1},  # ends by the kill
                      [{"name": "di", "nodes": ["di_controller"], "parameters": {"di_controller": DI}}])
    process = subprocess.Popen([sys.executable, "-m", "nanopos_tools.cli.main", "experiment", "run", str(path),
                                "--bags", str(tmp_path), "--json"], env=ros_session.env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        loops: list[int] = []
        while time.monotonic() < deadline:  # the loop runs and the recorder has written frames
            recorded = sum(f.stat().st_size for f in tmp_path.glob("killed-*/di/*.mcap"))
            params = list(tmp_path.glob("killed-*/di.params.yaml"))
            loops = _children_with(str(params[0])) if params and recorded > 200_000 else []
            if loops:
                break
            time.sleep(0.2)
        assert loops, "the loop never ran: " + "".join(p.read_text() for p in tmp_path.glob("killed-*/di.log"))
        for pid in loops:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)  # the composed loop: stage, trajectory and controller die at once
        stdout, stderr = process.communicate(timeout=300)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        for params in tmp_path.glob("killed-*/di.params.yaml"):  # nothing of the run left behind
            for pid in _children_with(str(params)):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
    assert process.returncode == 1, stderr[-2000:]
    assert "Traceback" not in stderr
    run = json.loads(stdout)["runs"][0]
    assert run["status"] == FAILED and "loop killed by signal 9" in run["reason"], run["verdict"]


def test_a_full_disk_ends_in_failed_with_a_summary_or_one_line(tmp_path, ros_session):
    mount = tmp_path / "full"
    mount.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        # The suite runs as root (developers and CI alike), where mount works: not being able to is a failure.
        pytest.fail(f"cannot mount a 2 MB tmpfs (the suite runs as root): {mounted.stderr.strip()}")
    try:
        # 0.5 s at 100 kHz records about 5 MB: the 2 MB disk fills during the run
        path = experiment(tmp_path, "fulldisk", 0.5, {"preset": "table_3_1", "seed": 1},
                          [{"name": "di", "nodes": ["di_controller"], "parameters": {"di_controller": DI}}])
        result = run_cli(ros_session, "experiment", "run", str(path), "--bags", str(mount))
        assert result.returncode == 1, result.stdout + result.stderr[-3000:]
        assert "Traceback" not in result.stderr + result.stdout, result.stderr[-3000:]
        summaries = list(mount.glob("fulldisk-*/summary.json"))
        if summaries and summaries[0].stat().st_size:
            summary = json.loads(summaries[0].read_text())
            assert summary["status"] == FAILED and summary["runs"][0]["status"] == FAILED, summary
            assert "No space left on device" in json.dumps(summary) or summary["runs"][0]["reason"]
        else:
            lines = [line for line in result.stderr.splitlines() if "summary.json could not be written" in line]
            assert len(lines) == 1 and "No space left on device" in lines[0], result.stderr[-3000:]
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)
