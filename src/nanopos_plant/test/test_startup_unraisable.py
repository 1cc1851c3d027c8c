"""A SIGINT that lands inside rclpy's Future.__init__ leaves a half-built Task whose __del__ fails:
after a signal of ours that one message is dropped (seen as "Exception ignored in ... Traceback" at
a SIGINT to a running foxglove_bridge, issue 20 items 9-10); without a signal it is printed."""
import gc
import subprocess
import sys

import pytest

pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

PROGRAM = """
import gc, sys
import rclpy.task as task
from nanopos_plant.nodes import startup
sys.unraisablehook = startup._unraisable
if sys.argv[1] == "signalled":
    startup._received.append(2)

class Interrupted(task.Task):
    def __init__(self):
        raise KeyboardInterrupt  # where a SIGINT can land: before Future.__init__ set _exception

try:
    Interrupted()
except KeyboardInterrupt:
    pass
gc.collect()
print("done")
"""


@pytest.mark.parametrize("state, printed", [("signalled", False), ("quiet", True)])
def test_the_half_built_future_message_is_dropped_only_after_a_signal(state, printed):
    result = subprocess.run([sys.executable, "-c", PROGRAM, state], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "done" in result.stdout, result.stderr
    assert ("Traceback" in result.stderr) is printed, result.stderr
    gc.collect()


SHUT_DOWN_CONTEXT = """
import gc, sys
import rclpy
from rclpy.executors import SingleThreadedExecutor
from nanopos_plant.nodes import startup
sys.unraisablehook = startup._unraisable
if sys.argv[1] == "signalled":
    startup._received.append(2)
rclpy.init()
rclpy.shutdown()  # what rclpy's own SIGINT handler does to the context
try:
    SingleThreadedExecutor()  # run_node_loop builds its executor just then
except RuntimeError:
    pass
gc.collect()
print("done")
"""


@pytest.mark.parametrize("state, printed", [("signalled", False), ("quiet", True)])
def test_the_half_built_executor_message_is_dropped_only_after_a_signal(state, printed):
    # seen in test_sigint at a SIGINT right after a controller's "ready" line (the "start-up" moment)
    # under load: "Exception ignored in: Executor.__del__ ... no attribute '_sigint_gc'"
    result = subprocess.run([sys.executable, "-c", SHUT_DOWN_CONTEXT, state], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0 and "done" in result.stdout, result.stderr
    assert ("_sigint_gc" in result.stderr) is printed, result.stderr


SWALLOWED = """
import gc, signal, sys, time
from nanopos_plant.nodes import startup
startup._phase = "node"
signal.signal(signal.SIGINT, startup._handler)
sys.unraisablehook = startup._unraisable
if sys.argv[1] == "signalled":
    startup._received.append(signal.SIGINT)

class Finalised:
    def __del__(self):
        raise KeyboardInterrupt  # where our handler's KeyboardInterrupt can land: inside a finalizer

try:
    Finalised()
    gc.collect()
    for _ in range(1000):  # the re-delivered signal interrupts this loop
        time.sleep(0.001)
    print("not stopped")
except KeyboardInterrupt:
    print("stopped")
"""


@pytest.mark.parametrize("state, printed", [("signalled", False), ("quiet", True)])
def test_our_keyboard_interrupt_swallowed_by_a_finalizer_is_dropped_and_delivered_again(state, printed):
    # seen in a fresh-clone test_sigint: SIGINT after irc_controller's "ready", the KeyboardInterrupt
    # landing in llvmlite's ObjectRef.__del__ ("Exception ignored in ... KeyboardInterrupt")
    result = subprocess.run([sys.executable, "-c", SWALLOWED, state], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert ("Traceback" in result.stderr) is printed, result.stderr
    assert result.stdout.strip() == ("stopped" if state == "signalled" else "not stopped"), result.stdout
