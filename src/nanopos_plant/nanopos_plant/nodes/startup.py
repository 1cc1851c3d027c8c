"""What every nanopos node process does first: signals and the DDS discovery default.

Kept free of rclpy (and of anything slow to import): the node packages' `nodes/__init__.py`
import it before a node module pulls in rclpy, numpy or numba, so that its handlers are in place
from the first line of nanopos code on (issue 20 item 10).

Signals (SIGINT and SIGTERM alike), by phase of the process:
- "start" (importing, before `run_node_loop` creates the ROS context): nothing exists yet that
  needs cleaning up, so the process ends at once with exit code 0 — an interrupted import would
  otherwise print a KeyboardInterrupt traceback, or the signal would wait for imports that take
  seconds on a loaded machine;
- "node" (context, node and executor exist): KeyboardInterrupt is raised in the main thread, and
  `run_node_loop` shuts the executor down, destroys the node and the context: exit code 0;
- "closing" (that cleanup is running, e.g. the recorder finishing its bag): a further signal is
  noted and ignored, so a second Ctrl-C cannot cut the bag's footer off (SIGKILL still works).
A signal the parent set to be ignored (SIG_IGN, e.g. `nohup`) stays ignored.

From exec on: the node executables lib/<pkg>/<exe> are minimal scripts (`executable_script`, not
console_scripts entry points) whose first statement blocks both signals; `install_signal_handlers`
unblocks them once the handlers are in place, so a signal sent in between waits for them ("start":
exit 0). `nanopos run` blocks them across its exec as well (`block_signals_for_exec`).
Python's own start-up (exec -> the script's first line: interpreter initialisation, `site`, the venv's
.pth files, the ros_wheels bootstrapper's re-exec; median ~150 ms here under load) is covered too where
GNU env can block signals: the executables' #! line is `#!/usr/bin/env -S --block-signal=INT,TERM
<python>` (nanopos_plant.nodes.executables.shebang), so the mask is in place before Python starts and
survives its exec. What is left is env's own first instant before it blocks (well under a millisecond):
a SIGINT then kills the process by the default action, no output (exit -2). Without such an env (the
plain #! line), a SIGINT in Python's start-up ends the process as Python does ("Fatal Python error:
init_import_site", a KeyboardInterrupt traceback, or now and then a KeyboardInterrupt printed and lost).
Measured before the env line (2-CPU machine, load ~11, 30 runs of `trajectory`): exec -> blocked median
147 ms (51-324 ms), blocked -> handlers (signal pending) median 39 ms.

DDS discovery: `keep_discovery_local()` sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in the
process when the user has not set it (issue 26 item 6), as env.sh does for a shell: Fast DDS then
talks over loopback and shared memory only. A user opens it with the variable (SUBNET, SYSTEM_DEFAULT).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_phase = "start"
_received: list[int] = []
_deferring = 0   # depth of signals_deferred() blocks
_pending = False  # a signal came inside one


def _handler(signum: int, frame: Any) -> None:
    global _pending
    _received.append(signum)
    if _phase == "start":
        os._exit(0)  # nothing to clean up yet (no ROS context, no file of ours open)
    if _phase == "node":
        if _deferring:
            _pending = True  # raised when the block ends
            return
        raise KeyboardInterrupt  # also on a repeat: a library may have swallowed the first


@contextmanager
def signals_deferred() -> Iterator[None]:
    """A block a signal must not cut in two (the recorder's write of one message into the MCAP chunk
    and its index): the KeyboardInterrupt comes when the block ends."""
    global _deferring, _pending
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if not _deferring and _pending and _phase == "node":
            _pending = False
            raise KeyboardInterrupt


def _unraisable(unraisable: Any) -> None:
    """sys.unraisablehook: drop the one message a signal of ours causes inside rclpy — the
    KeyboardInterrupt can land in `rclpy.task.Future.__init__` (the executor making a Task for a
    callback) before `_exception` is set, and the half-built Task's `__del__` then fails with an
    AttributeError printed as "Exception ignored in ... Traceback" (seen at a SIGINT to a running
    foxglove_bridge); likewise rclpy's own SIGINT handler shuts the context down, so an executor built
    just then fails in `SignalHandlerGuardCondition(context)` and the half-built executor's and guard
    condition's `__del__` fail the same way (seen at a SIGINT right after a controller's "ready" line,
    under load). Only AttributeErrors in rclpy's `__del__` methods after a signal of ours are dropped;
    everything else goes to Python's own hook.

    And our own KeyboardInterrupt, when the handler raised it inside a finalizer (a `__del__` cannot
    pass it on: Python prints "Exception ignored in ... KeyboardInterrupt"; seen in llvmlite's
    `ObjectRef.__del__` while numba compiled in a fresh clone): the message is dropped and the
    signal delivered again a moment later (from a timer thread: raised here, it would land in this
    hook), so the node still stops, at a bytecode outside the finalizer."""
    obj = getattr(unraisable, "object", None)
    if _received and unraisable.exc_type is KeyboardInterrupt and _phase == "node":
        timer = threading.Timer(0.002, os.kill, (os.getpid(), _received[-1]))
        timer.daemon = True
        timer.start()
        return
    if (_received and unraisable.exc_type is AttributeError
            and str(getattr(obj, "__qualname__", "")).endswith(".__del__")
            and str(getattr(obj, "__module__", "")).startswith("rclpy.")):
        return
    sys.__unraisablehook__(unraisable)


def install_signal_handlers() -> None:
    """Handle SIGINT/SIGTERM as the module docstring says; idempotent, main thread only."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in _SIGNALS:
        current = signal.getsignal(signum)
        if current is signal.SIG_IGN:
            continue
        signal.signal(signum, _handler)
    sys.unraisablehook = _unraisable
    # `nanopos run` blocks both across its exec (see the module docstring): deliver what came meanwhile
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def is_node_executable(argv0: str | None = None) -> bool:
    """This process is a node executable (`lib/nanopos_<pkg>/<exe>`, the way `ros2 run` and
    `nanopos run` start it), not a process that merely imports a node module (the CLI, pytest)."""
    path = os.path.realpath(argv0 if argv0 is not None else (sys.argv[0] if sys.argv else ""))
    parent = os.path.dirname(path)
    return os.path.basename(os.path.dirname(parent)) == "lib" and os.path.basename(parent).startswith("nanopos_")


def install_if_node_executable(argv0: str | None = None) -> bool:
    """Install the handlers now if this process is a node executable; True if installed (a process
    that merely imports a node module keeps its own SIGINT behaviour)."""
    if not is_node_executable(argv0):
        return False
    install_signal_handlers()
    return True


def exit_now_if_node_executable(code: int) -> None:
    """In a node executable whose node, executor and ROS context are already destroyed: end the
    process now with `code`, skipping the interpreter's finalisation — which takes seconds once numba
    compiled (llvmlite's teardown: 3.8 s for one jitted function on this machine), too long for
    "ends within 2 s of SIGINT". Nothing is left that needs it: files are closed, DDS is finished."""
    if not is_node_executable():
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def enter_node_phase() -> None:
    """From now a signal raises KeyboardInterrupt (the caller creates the context and the node)."""
    global _phase
    install_signal_handlers()
    _phase = "node"


def enter_closing_phase() -> None:
    """From now further signals are ignored while the caller cleans up."""
    global _phase
    _phase = "closing"


def signal_received() -> bool:
    """A SIGINT/SIGTERM arrived since the process started."""
    return bool(_received)


def executable_script(module: str) -> str:
    """The text after the #! line of a node executable lib/<pkg>/<exe> that runs `module`'s main()
    (written by the packages' setup.py through nanopos_plant/nodes/executables.py). Its first statement
    blocks SIGINT/SIGTERM, as `block_signals_for_exec` does for `nanopos run` (`_signal`, the C module
    `signal` wraps: nothing to import first); `install_signal_handlers` unblocks them once the handlers
    are in place, so a signal sent in between is delivered then and ends the process cleanly. Called
    explicitly (not only by the nodes package's import), so that signals are never left blocked if the
    executable runs under another path, and before the node module starts any thread (a thread
    inherits the mask)."""
    names = ", ".join(f"_signal.{signum.name}" for signum in _SIGNALS)
    return (f"# nanopos node executable for {module} (nanopos_plant.nodes.startup.executable_script)\n"
            f"import _signal; _signal.pthread_sigmask(_signal.SIG_BLOCK, {{{names}}})\n"
            "from nanopos_plant.nodes.startup import install_signal_handlers\n"
            "install_signal_handlers()\n"
            "import sys\n"
            f"from {module} import main\n"
            "sys.exit(main())\n")


def block_signals_for_exec() -> None:
    """Block SIGINT/SIGTERM before exec'ing a nanopos node: the mask survives exec, and the node's
    `install_signal_handlers` unblocks them once its handlers are in place."""
    signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)


@contextmanager
def signals_blocked_for_node_children(executable: str) -> Iterator[None]:
    """Start a child process inside this block: when `executable` is a nanopos node executable, the
    child inherits SIGINT/SIGTERM blocked across its exec (as with `nanopos run`), so one sent during
    its Python start-up waits for its handlers instead of ending it in a traceback; this thread's
    mask is restored after. Any other executable is started as it is (it would never unblock them)."""
    if not is_node_executable(executable):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def keep_discovery_local(environ: Any = None) -> bool:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the user set it; True if it was set here.
    Must run before rclpy.init (rmw reads the variable when the context is created)."""
    env = os.environ if environ is None else environ
    if env.get(DISCOVERY_RANGE, "").strip():
        return False
    env[DISCOVERY_RANGE] = "LOCALHOST"
    return True
