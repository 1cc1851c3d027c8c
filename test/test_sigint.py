"""Every node ends cleanly on the first SIGINT at any moment, start-up included, within 2 s (issue
20 item 10). For every node executable (the composed loop container, recorder, player and bridge
included), started the `ros2 run` way (lib/<pkg>/<exe>), a SIGINT is sent at several moments:
- `handlers`: the moment nanopos code first runs — seen as SIGTERM turning up in the process'
  caught-signal mask (/proc/<pid>/status SigCgt; Python itself leaves SIGTERM alone), while the
  node module is still importing rclpy, numpy, numba;
- `importing`: a random moment of the next 1.5 s (imports, rclpy.init, node construction);
- `start-up`: when its first line of output appears (construction, discovery);
- `running`: 2 s after that (spinning, waiting for peers, recording, playing).
Each must exit within 2 s with code 0 and no traceback. The moments before `handlers`: a SIGINT at
random moments between exec and the handlers (test_first_sigint_in_the_first_moments_after_exec_...):
from the executable's first statement on (it blocks SIGINT/SIGTERM until the handlers unblock them)
the same holds, and where GNU env can block signals the #! line blocks them before Python starts
(nanopos_plant.nodes.executables.shebang), so only env's own first instant is left: a SIGINT then
kills the process with no output (counted as "killed"). With the plain #! line, Python's own start-up
ends the process as Python does (killed, "Fatal Python error: init_import_site", exit 1) or, now and
then, prints the KeyboardInterrupt and goes on (the SIGINT lost): counted and printed, not claimed clean.
`python test/test_sigint.py [RUNS]` measures exec -> blocked and exec -> handlers.
Seen before: the recorder ignored a SIGINT during its start-up and recorded on until a second one;
a SIGINT during imports printed a KeyboardInterrupt traceback; one during the recorder's
construction ended in an AttributeError traceback from rclpy.shutdown; one 0.1-0.4 s after exec, in
the former console script's importlib.metadata entry-point lookup, a KeyboardInterrupt traceback."""
import collections
import os
import random
import re
import signal
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from nanopos_tools.testing import RosProcess

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
EXIT_WITHIN_S = 2.0
MOMENTS = ("handlers", "importing", "start-up", "running")


def _executables() -> list[tuple[str, str]]:
    found = []
    for exe in sorted((ROOT / "install").glob("nanopos_*/lib/nanopos_*/*")):
        if exe.name != "nanopos" and exe.is_file():
            found.append((exe.parent.name, exe.name))
    return found


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    from nanopos_tools.bags.synthetic import write_synthetic_bag

    path = tmp_path_factory.mktemp("play") / "bag"
    write_synthetic_bag(path, 2.0)  # long enough to be still playing at "running"
    return path


def _arguments(name: str, tmp_path: Path, bag: Path, index: int) -> list[str]:
    if name == "recorder":
        return ["-p", "all_topics:=true", "-p", f"output:={tmp_path / f'bag{index}'}"]
    if name == "player":
        return ["-p", f"bag:={bag}"]
    if name == "foxglove_bridge":
        return ["-p", "port:=0"]  # any free port: other runs on this machine may hold 8765
    if name == "identifier":
        return ["-p", "sample_rate_hz:=10000.0"]
    return []


def _caught_signals(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return int(line.split()[1], 16)
    return 0


def _wait_for_moment(process: RosProcess, moment: str, rng: random.Random, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    term_bit = 1 << (signal.SIGTERM - 1)
    while time.monotonic() < deadline and process.alive():
        try:
            if _caught_signals(process.process.pid) & term_bit:
                break
        except OSError:
            return False
        time.sleep(0.002)
    else:
        return False
    if moment == "importing":
        time.sleep(rng.uniform(0.0, 1.5))
    elif moment in ("start-up", "running"):
        while time.monotonic() < deadline and process.alive() and not process.output().strip():
            time.sleep(0.01)
        if moment == "running":
            time.sleep(2.0)
    return process.alive()


@pytest.mark.parametrize("package, name", _executables(), ids=lambda value: value)
def test_first_sigint_ends_the_node_cleanly_at_any_moment(package, name, ros_session, tmp_path, small_bag):
    exe = ROOT / "install" / package / "lib" / package / name
    rng = random.Random()
    failures = []
    for index, moment in enumerate(MOMENTS):
        arguments = _arguments(name, tmp_path, small_bag, index)
        process = RosProcess([str(exe), *(["--ros-args", *arguments] if arguments else [])], ros_session.env, name)
        ros_session.processes.append(process)
        if not _wait_for_moment(process, moment, rng):
            failures.append(f"{moment}: the node exited before the moment ({process.process.returncode}):\n"
                            f"{process.output()[-2000:]}")
            continue
        sent = time.monotonic()
        process.process.send_signal(signal.SIGINT)
        try:
            process.process.wait(timeout=EXIT_WITHIN_S + 8.0)
        except Exception:  # noqa: BLE001 - reported below; the session stops it
            failures.append(f"{moment}: still running 10 s after SIGINT:\n{process.output()[-2000:]}")
            continue
        took = time.monotonic() - sent
        output = process.output()
        if process.process.returncode != 0 or "Traceback" in output or took > EXIT_WITHIN_S:
            failures.append(f"{moment}: exit {process.process.returncode} after {took:.2f} s:\n{output[-2000:]}")
    assert not failures, "\n\n".join(failures)


def test_nanopos_run_ends_the_node_cleanly_on_a_sigint_during_python_start_up(ros_session):
    # `nanopos run` blocks SIGINT/SIGTERM across its exec; the node's handlers unblock them: a SIGINT
    # sent the moment the process image becomes the node's (Python still starting, before any
    # nanopos code) waits for them instead of ending in Python's KeyboardInterrupt traceback.
    import sys

    for attempt in range(3):
        process = ros_session.start([sys.executable, "-m", "nanopos_tools.cli.main", "run", "nanopos_plant",
                                     "trajectory"], name="trajectory")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and process.alive():
            try:
                if "lib/nanopos_plant/trajectory" in Path(f"/proc/{process.process.pid}/cmdline").read_text():
                    break
            except OSError:
                pass
            time.sleep(0.001)
        time.sleep(0.02 * attempt)
        sent = time.monotonic()
        process.process.send_signal(signal.SIGINT)
        process.process.wait(timeout=10)
        took = time.monotonic() - sent
        assert process.process.returncode == 0 and took <= EXIT_WITHIN_S, (attempt, took, process.output())
        assert "Traceback" not in process.output(), process.output()


# One node executable per package: every executable is the same generated script but for the module.
FIRST_MOMENTS_EXECUTABLES = (("nanopos_plant", "trajectory"), ("nanopos_control", "di_controller"),
                             ("nanopos_ident", "identifier"), ("nanopos_tools", "recorder"),
                             ("nanopos_bringup", "loop"))
FIRST_MOMENTS_RUNS = 16  # per executable
FIRST_MOMENTS_S = 0.5    # the first run's window; then the median exec -> handlers seen (~0.15-0.4 s here)
STILL_RUNNING = -999     # FirstMoment.returncode of a process still running 10 s after the SIGINT
_BIT = {signum: 1 << (signum - 1) for signum in (signal.SIGINT, signal.SIGTERM)}


@dataclass
class FirstMoment:
    """One SIGINT sent in the first moments after exec: when, in which phase, and what came of it."""
    sent_s: float           # after Popen returned (= after exec)
    phase: str              # "python" (neither blocked nor handled yet), "blocked", "handlers"
    blocked_s: float | None  # SIGINT seen blocked (the executable's first statement ran)
    handlers_s: float | None  # SIGTERM seen caught (nanopos' handlers installed)
    returncode: int
    took_s: float
    output: str


def _signal_state(pid: int) -> tuple[int, int]:
    """(blocked, caught) signal masks of the process' main thread."""
    blocked = caught = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigBlk:"):
            blocked = int(line.split()[1], 16)
        elif line.startswith("SigCgt:"):
            caught = int(line.split()[1], 16)
    return blocked, caught


def _sigint_at(command: list[str], env: dict[str, str], at_s: float, ros_session) -> FirstMoment:
    """Start `command`, send SIGINT `at_s` after exec (polling the signal masks meanwhile), wait for the end."""
    process = RosProcess(command, env, Path(command[0]).name)
    started = time.monotonic()  # Popen returns once the child has exec'd
    ros_session.processes.append(process)
    blocked_s = handlers_s = None
    while process.alive():
        now = time.monotonic() - started
        try:
            blocked, caught = _signal_state(process.process.pid)
        except OSError:
            break
        if blocked_s is None and blocked & _BIT[signal.SIGINT]:
            blocked_s = now
        if handlers_s is None and caught & _BIT[signal.SIGTERM]:
            handlers_s = now
        if now >= at_s:
            break
    sent = time.monotonic()
    sent_s = sent - started
    phase = "handlers" if handlers_s is not None else "blocked" if blocked_s is not None else "python"
    try:
        process.process.send_signal(signal.SIGINT)
    except ProcessLookupError:
        pass
    try:
        process.process.wait(timeout=EXIT_WITHIN_S + 8.0)
    except Exception:  # noqa: BLE001 - reported as a failure; the session stops it
        pass
    returncode = process.process.returncode if process.process.returncode is not None else STILL_RUNNING
    return FirstMoment(sent_s, phase, blocked_s, handlers_s, returncode, time.monotonic() - sent, process.output())


def _pythons_own(moment: FirstMoment, exe: Path) -> str | None:
    """How the SIGINT ended the process if it came before the executable's first statement had blocked
    it (Python's own start-up), else None: "killed" by it before Python installed its handler (no
    output, exit -2); "Fatal Python error: init_<step>" (a KeyboardInterrupt while the interpreter
    initialises: sys streams, site; exit 1) or a bare "KeyboardInterrupt" (no frame; exit 1);
    "swallowed" (a KeyboardInterrupt that Python's start-up printed and went on from — in a .pth file
    ("Error processing line 1 of ...pth") or in computing sys.path[0] ("Failed checking if argv[0] is an
    import path entry"): the node then starts and runs on, the SIGINT lost); or "first line" (a
    KeyboardInterrupt pending from the start-up, raised at the executable's first line, the one that
    blocks: exit -2, or 130 when raised just after the mask call). A traceback through the executable
    past that line, or through nanopos code, came from after that point: the gap under test, never
    Python's."""
    if moment.phase != "python":
        return None
    output = moment.output.strip()
    if moment.returncode == -signal.SIGINT and not output:
        return "killed"
    if _env_blocks(exe):
        # `env --block-signal` blocked SIGINT before Python started: only env's own first instant
        # (killed, above) is before the mask; anything else is the gap under test
        return None
    if "KeyboardInterrupt" not in output:
        return None
    frames = re.findall(r'^\s*File "([^"]+)", line (-?\d+)', output, re.M)
    if not any(file == str(exe) or "/nanopos_" in file for file, _ in frames):
        if moment.returncode == 1:
            fatal = re.search(r"^Fatal Python error: (init_\w+)", output, re.M)
            return f"Fatal Python error: {fatal.group(1)}" if fatal else "KeyboardInterrupt, exit 1"
        if moment.returncode == STILL_RUNNING:
            return "swallowed"
        return None
    block_line = next((n for n, line in enumerate(exe.read_text().splitlines(), 1) if "pthread_sigmask" in line), 0)
    # -2: Python re-raised SIGINT; 130: it could not (the mask call had returned: SIGINT blocked)
    if (moment.returncode in (-signal.SIGINT, 128 + signal.SIGINT) and output.endswith("KeyboardInterrupt")
            and len(frames) == 1 and frames[0][0] == str(exe) and int(frames[0][1]) <= block_line):
        return "first line"
    return None


def _env_blocks(exe: Path) -> bool:
    """The executable's #! line blocks SIGINT/SIGTERM before Python starts (executables.shebang)."""
    from nanopos_plant.nodes.executables import BLOCK_SIGNALS

    return BLOCK_SIGNALS in exe.read_text().partition("\n")[0]


def test_every_node_executable_is_the_generated_minimal_script():
    # What the first-moments test relies on, for all of them: lib/<pkg>/<exe> for every
    # nodes/<exe>_node.py, with the venv's Python in the #! line and the text of
    # startup.executable_script (no console-script entry-point lookup); a stale install fails here.
    import sys

    from nanopos_plant.nodes.executables import interpreter, shebang
    from nanopos_plant.nodes.startup import executable_script

    expected = {}
    for nodes in sorted(ROOT.glob("src/nanopos_*/nanopos_*/nodes")):
        package = nodes.parent.name
        for module in sorted(nodes.glob("*_node.py")):
            expected[(package, module.stem[:-len("_node")])] = f"{package}.nodes.{module.stem}"
    assert set(_executables()) == set(expected), "install/ differs from src/: run `make setup`"
    for (package, name), module in expected.items():
        text = (ROOT / "install" / package / "lib" / package / name).read_text()
        header, _, body = text.partition("\n")
        assert Path(interpreter(header)).resolve() == Path(sys.executable).resolve(), (name, header)
        assert header == shebang(f"#!{interpreter(header)}\n").rstrip("\n"), (name, header)
        assert body == executable_script(module), f"{package}/{name} is not the generated script: run `make setup`"


@pytest.mark.parametrize("package, name", FIRST_MOMENTS_EXECUTABLES, ids=lambda value: value)
def test_first_sigint_in_the_first_moments_after_exec_ends_the_node_cleanly(package, name, ros_session, tmp_path,
                                                                            small_bag):
    # The moments the test above starts from ("handlers") and before: the executable as `ros2 run` starts
    # it. A SIGINT at a random moment between exec and the handlers must end the process with exit 0 and
    # no traceback, except during Python's own start-up before the executable's first line (see
    # _pythons_own): those are counted, not excused silently. Seen before: KeyboardInterrupt tracebacks
    # from the console script's importlib.metadata entry-point lookup (~0.1-0.3 s after exec).
    exe = ROOT / "install" / package / "lib" / package / name
    rng = random.Random()
    moments: list[FirstMoment] = []
    for index in range(FIRST_MOMENTS_RUNS):
        # the moments before the handlers (what the test above does not cover): up to the median
        # exec -> handlers seen so far (the first run: up to FIRST_MOMENTS_S); every other run between
        # the median moments of "blocked" and "handlers", the window the executable's mask covers
        handlers = [m.handlers_s for m in moments if m.handlers_s is not None]
        blocked = [m.blocked_s for m in moments if m.blocked_s is not None]
        high = statistics.median(handlers) if handlers else FIRST_MOMENTS_S
        low = min(statistics.median(blocked), high) if blocked and index % 2 else 0.0
        arguments = _arguments(name, tmp_path, small_bag, index)
        command = [str(exe), *(["--ros-args", *arguments] if arguments else [])]
        moments.append(_sigint_at(command, ros_session.env, rng.uniform(low, high), ros_session))
    counts = {phase: sum(m.phase == phase for m in moments) for phase in ("python", "blocked", "handlers")}
    pythons = collections.Counter(kind for m in moments if (kind := _pythons_own(m, exe)))
    failures = [m for m in moments if not _pythons_own(m, exe)
                and (m.returncode != 0 or "Traceback" in m.output or m.took_s > EXIT_WITHIN_S)]
    print(f"{name}: SIGINT sent in phase {counts}; in Python's own start-up: {dict(pythons)}; "
          f"failures {len(failures)}")
    assert not failures, "\n\n".join(
        f"SIGINT {m.sent_s:.3f} s after exec ({m.phase}; blocked at {m.blocked_s}, handlers at {m.handlers_s}): "
        f"exit {m.returncode} after {m.took_s:.2f} s:\n{m.output[-1500:]}" for m in failures)
    # the moments were before the handlers, the test's point (the window shrinks to them after the first run)
    assert counts["python"] + counts["blocked"] >= FIRST_MOMENTS_RUNS // 3, counts


def _measure_start_up(runs: int) -> None:
    """`python test/test_sigint.py [RUNS]`: exec -> SIGINT blocked and exec -> handlers of the executables
    above, and exec -> the first statement of a one-line script under the venv's Python (its own start-up),
    with and without the ROS wheels' bootstrap variable (unset, the venv's site re-execs Python once)."""
    import os
    import statistics
    import subprocess
    import sys
    import tempfile

    def start_up(command: list[str], env: dict[str, str], handlers: bool = True) -> tuple[float | None, float | None]:
        process = subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, start_new_session=True)
        started = time.monotonic()
        blocked_s = handlers_s = None
        try:
            while (handlers_s if handlers else blocked_s) is None and time.monotonic() - started < 30 \
                    and process.poll() is None:
                now = time.monotonic() - started
                try:
                    blocked, caught = _signal_state(process.pid)
                except OSError:
                    break
                if blocked_s is None and blocked & _BIT[signal.SIGINT]:
                    blocked_s = now
                if caught & _BIT[signal.SIGTERM]:
                    handlers_s = now
        finally:
            process.kill()
            process.wait()
        return blocked_s, handlers_s

    def summary(values: list[float | None]) -> str:
        seen = [v * 1e3 for v in values if v is not None]
        if not seen:
            return "never seen"
        return (f"median {statistics.median(seen):5.1f} ms, min {min(seen):5.1f}, max {max(seen):5.1f} "
                f"({len(seen)}/{len(values)} seen)")

    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as script:
        script.write("import _signal; _signal.pthread_sigmask(_signal.SIG_BLOCK, {2, 15}); import time; "
                     "time.sleep(30)\n")
    for bootstrapped in (True, False):
        env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(150, 230)))
        if bootstrapped:
            env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
        else:
            env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
        print(f"== _ROS_WHEELS_BOOTSTRAP_COMPLETE {'set (as under ros2 run / pytest)' if bootstrapped else 'unset'}")
        measured = [start_up([sys.executable, script.name], env, False) for _ in range(runs)]
        print(f"python's own start-up (exec -> a script's first line): {summary([b for b, _ in measured])}")
        for package, name in FIRST_MOMENTS_EXECUTABLES:
            exe = ROOT / "install" / package / "lib" / package / name
            measured = [start_up([str(exe)], env) for _ in range(runs)]
            print(f"{package}/{name}: exec -> blocked {summary([b for b, _ in measured])}; "
                  f"exec -> handlers {summary([h for _, h in measured])}")
    os.unlink(script.name)


if __name__ == "__main__":
    import sys

    _measure_start_up(int(sys.argv[1]) if len(sys.argv) > 1 else 30)


def test_nanopos_launch_children_end_cleanly_on_a_sigint_during_their_python_start_up(ros_session):
    # `nanopos launch` starts node executables with SIGINT/SIGTERM blocked across the exec (as
    # `nanopos run`): a SIGINT to a child the moment its process image is the node's, Python still
    # starting, waits for the node's handlers and ends it with 0, not in a traceback.
    import sys

    launch = ros_session.start([sys.executable, "-m", "nanopos_tools.cli.main", "launch", "nanopos_bringup",
                                "distributed_loop.launch.yaml"], name="launch")
    signalled: dict[int, float] = {}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(signalled) < 3 and launch.alive():
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) in signalled:
                continue
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmdline = (entry / "cmdline").read_text()
            except (OSError, IndexError, ValueError):
                continue
            if ppid == launch.process.pid and "/lib/nanopos_" in cmdline:
                os.kill(int(entry.name), signal.SIGINT)
                signalled[int(entry.name)] = time.monotonic()
        time.sleep(0.001)
    assert len(signalled) == 3, (signalled, launch.output())  # stage, trajectory, di_controller
    launch.process.wait(timeout=30)
    output = launch.output()
    codes = re.findall(r"\[launch\] (\S+) exited with (-?\d+)", output)
    assert len(codes) == 3 and all(code == "0" for _, code in codes), output
    assert "Traceback" not in output, output
