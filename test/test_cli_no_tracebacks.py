"""Issue 20 item 9: no Python traceback reaches a user from any `nanopos` command — one line with
the reason and exit 1 (2 for usage) — and a closed pipe ends a command quietly."""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from nanopos_tools.cli import main as cli_main
from nanopos_tools.testing import next_domain_id, ros_environment

NANOPOS = [sys.executable, "-m", "nanopos_tools.cli.main"]

# Bad input for every sub-command `nanopos --help` lists (a new command without a case fails the
# coverage test below). Paths are relative to a folder holding the files made by `_files`.
CASES: dict[str, list[list[str]]] = {
    "run": [["run", "nanopos_plant", "no_such_node"], ["run", "nanopos_plant", "stage", "--ros-args", "-p", "x:=1"]],
    "node": [["node", "list", "--bogus"]],
    "topic": [["topic", "echo", "/x/nothing", "--once", "--timeout", "1"]],
    "param": [["param", "get", "/no_node", "seed"], ["param", "load", "/no_node", "bad.yaml"]],
    "bag": [["bag", "info", "missing"], ["bag", "record", "-o", "exists", "/x/measurement"],
            ["bag", "play", "missing"]],
    "analyze": [["analyze", "missing"], ["analyze", "notabag"], ["analyze", "text.txt"]],
    "experiment": [["experiment", "check", "bad.yaml"], ["experiment", "run", "missing"],
                   ["experiment", "check", "text.txt"]],
    "demo": [["demo", "--bogus"]],
    "launch": [["launch", "missing.launch.yaml"], ["launch", "bad.yaml"]],
    "reproduce": [["reproduce", "9.9"], ["reproduce", "--quick", "--output", "/proc/no/such.md", "3.8"]],
    "tune": [["tune", "di", "--fix", "filter_cutof_hz=2000"], ["tune", "di", "--plant", "bad.yaml"],
             ["tune", "di", "--max-evaluations", "2", "--write-params", "/proc/no/such.yaml"]],
    "ident": [["ident", "missing"], ["ident", "notabag"],
              ["ident", "missing", "--write-stage", "out.yaml", "--base-preset", "no_such_preset"]],
    "loop": [["loop", "di", "--params", "bad.yaml"], ["loop", "di", "--params", "missing.yaml"],
             ["loop", "di", "--plant", "bad.yaml"], ["loop", "di", "--set", "integral_gian=1"]],
    "export": [["export", "di", "--params", "bad.yaml", "-o", "out"], ["export", "di", "-o", "/proc/no/such"]],
    "image": [["image", "missing"], ["image", "scan", "/proc/no/such", "--quick"]],
    "sweep": [["sweep", "bad.yaml"], ["sweep", "missing", "--dry-run"], ["sweep", "text.txt"]],
    "daemon": [["daemon", "restart"]],
}


def _files(folder: Path) -> None:
    (folder / "bad.yaml").write_text("not: [valid yaml\n")
    (folder / "text.txt").write_text("hello\n")
    (folder / "exists").mkdir()
    bag = folder / "notabag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: 3\n")
    (bag / "notabag_0.mcap").write_bytes(b"not an mcap file")


def test_every_command_has_a_bad_input_case():
    parser = cli_main.build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(commands) == set(CASES)


@pytest.mark.ros  # graph commands look for nodes over DDS (a private domain per call)
@pytest.mark.parametrize("args", [args for cases in CASES.values() for args in cases], ids=" ".join)
def test_bad_input_gives_one_line_and_no_traceback(args, tmp_path):
    from nanopos_tools.cli.daemon import stop_daemon

    _files(tmp_path)
    env = ros_environment(next_domain_id())
    try:
        result = subprocess.run([*NANOPOS, *args], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                                env=env, stdin=subprocess.DEVNULL)
    finally:
        stop_daemon(env)  # the one a graph or param command started in that domain
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode in (1, 2), (result.returncode, result.stderr)
    if result.returncode == 1:
        errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and len(errors[0]) > len("error: "), result.stderr
    else:
        assert "usage:" in result.stderr


def test_a_closed_pipe_ends_quietly(tmp_path):
    """`nanopos experiment list | head -0`: the reader is gone before the first write."""
    process = subprocess.Popen([*NANOPOS, "experiment", "list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               env=ros_environment(next_domain_id()), stdin=subprocess.DEVNULL)
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()  # long before the command has imported anything, let alone printed
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=120) == cli_main.BROKEN_PIPE_EXIT  # 128 + SIGPIPE, as a shell reports git
    assert stderr == "", stderr  # neither a traceback nor "Exception ignored ... BrokenPipeError"


def test_an_unexpected_error_is_one_line_unless_debugging(monkeypatch, capsys):
    def broken(args: argparse.Namespace) -> int:
        raise KeyError("gain")

    import nanopos_tools.cli.tune as tune

    monkeypatch.setattr(tune, "run", broken)
    monkeypatch.delenv(cli_main.DEBUG_VARIABLE, raising=False)
    assert cli_main.main(["tune", "di"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == "error: 'gain' (KeyError; NANOPOS_DEBUG=1 shows where)", err
    monkeypatch.setenv(cli_main.DEBUG_VARIABLE, "1")
    with pytest.raises(KeyError):
        cli_main.main(["tune", "di"])


def test_help_documents_exit_codes_and_debug_variable(capsys):
    with pytest.raises(SystemExit) as done:
        cli_main.main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "NANOPOS_DEBUG=1" in out and "141" in out and "2 a usage error" in out
