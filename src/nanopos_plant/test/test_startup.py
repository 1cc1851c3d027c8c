"""nanopos_plant.nodes.startup without ROS: the DDS discovery default, the node-executable check,
and a signal inside signals_deferred() raising only when the block ends (in a child process, so
this test run keeps its own SIGINT handling)."""
import subprocess
import sys
import textwrap

from nanopos_plant.nodes import startup


def test_discovery_range_defaults_to_localhost_only_when_unset():
    env: dict[str, str] = {}
    assert startup.keep_discovery_local(env) and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": ""}
    assert startup.keep_discovery_local(env) and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}  # the user opened it: kept
    assert not startup.keep_discovery_local(env) and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def test_only_node_executables_get_the_handlers_at_import():
    assert startup.is_node_executable("/ws/install/nanopos_tools/lib/nanopos_tools/recorder")
    assert not startup.is_node_executable("/ws/.venv/bin/pytest")
    assert not startup.is_node_executable("/ws/src/nanopos_tools/nanopos_tools/cli/main.py")
    assert not startup.is_node_executable("/opt/ros/lib/demo_nodes_py/talker")


def test_a_signal_in_a_deferred_block_is_raised_when_it_ends():
    code = textwrap.dedent("""
        import os, signal
        from nanopos_plant.nodes import startup
        startup.enter_node_phase()
        events = []
        try:
            with startup.signals_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                sum(range(100000))  # the handler has run by now (between bytecodes)
                events.append("block finished")
        except KeyboardInterrupt:
            events.append("KeyboardInterrupt after the block")
        startup.enter_closing_phase()
        os.kill(os.getpid(), signal.SIGINT)  # while closing: noted, ignored
        sum(range(100000))
        events.append("closing went on")
        print(events)
    """)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(["block finished", "KeyboardInterrupt after the block", "closing went on"])


def test_node_executables_block_signals_from_before_python_starts_where_env_can():
    # issue 20 item 10: GNU env's --block-signal puts SIGINT/SIGTERM in the mask before exec'ing
    # Python, so Python's own start-up is covered too; the plain #! line where env cannot do it
    import subprocess
    import sys

    from nanopos_plant.nodes.executables import env_blocks_signals, interpreter, shebang

    plain = f"#!{sys.executable}\n"
    assert shebang(plain, env_ok=False) == plain
    assert shebang("#!/usr/bin/python3 -E\n", env_ok=True) == "#!/usr/bin/python3 -E\n"  # options: env -S would split
    line = shebang(plain, env_ok=True)
    assert line == f"#!/usr/bin/env -S --block-signal=INT,TERM {sys.executable}\n"
    assert interpreter(line.rstrip("\n")) == interpreter(plain.rstrip("\n")) == sys.executable
    if env_blocks_signals():  # this machine's env: the mask the Python under it starts with
        probe = "import signal; print(sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, [])))"
        out = subprocess.run(["/usr/bin/env", "--block-signal=INT,TERM", sys.executable, "-c", probe],
                             capture_output=True, text=True, check=True).stdout
        assert out.strip() == "[2, 15]"
    assert not env_blocks_signals("/nonexistent/env")
