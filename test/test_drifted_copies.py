"""One copy of each fact that had drifted (issue 22 item 4), checked on the source (AST, no ROS):
one node-loop runner, one drain period, one instability message, distinct class names."""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _modules() -> dict[str, ast.Module]:
    """Every package module under src/ (not the packages' tests), by path relative to src/."""
    found = {}
    for path in sorted(SRC.glob("*/*/**/*.py")):
        rel = path.relative_to(SRC)
        if rel.parts[1] == "test" or "test" in rel.parts[2:-1]:
            continue
        found[str(rel)] = ast.parse(path.read_text(encoding="utf-8"), str(rel))
    return found


MODULES = _modules()


def _strings(tree: ast.Module) -> list[str]:
    """The literal text a module's code builds (string constants, literal parts of f-strings), not
    its docstrings and comments, which may quote a message."""
    docstrings = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)}
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docstrings]


def _called(tree: ast.Module, dotted: str) -> bool:
    return any(isinstance(n, ast.Call) and ast.unparse(n.func) == dotted for n in ast.walk(tree))


def test_the_modules_are_found() -> None:
    # guards the checks below against a glob that finds nothing (each would then pass vacuously)
    assert "nanopos_plant/nanopos_plant/nodes/common.py" in MODULES
    assert "nanopos_bringup/nanopos_bringup/nodes/loop_node.py" in MODULES
    assert len(MODULES) > 50


def test_one_drain_period() -> None:
    assigned = [name for name, tree in MODULES.items() for n in ast.walk(tree)
                if isinstance(n, (ast.Assign, ast.AnnAssign))
                for target in (n.targets if isinstance(n, ast.Assign) else [n.target])
                if isinstance(target, ast.Name) and "DRAIN" in target.id]
    assert assigned == ["nanopos_plant/nanopos_plant/nodes/lockstep.py"], assigned
    loop_node = MODULES["nanopos_bringup/nanopos_bringup/nodes/loop_node.py"]
    imported = [a.name for n in ast.walk(loop_node) if isinstance(n, ast.ImportFrom)
                and n.module == "nanopos_plant.nodes.lockstep" for a in n.names]
    assert "DRAIN_PERIOD_S" in imported  # the composed loop drains with the lockstep's period


def test_one_node_loop_runner() -> None:
    """rclpy's context is created and shut down in one place, `run_node_loop` (executor shut down
    first: the fix for the SIGSEGV on SIGINT); the CLI's own short-lived context and the CLI daemon's
    long-lived one (a graph cache, no node of the suite) are the others."""
    runner = {"nanopos_plant/nanopos_plant/nodes/common.py", "nanopos_tools/nanopos_tools/cli/ros.py",
              "nanopos_tools/nanopos_tools/cli/daemon_server.py"}
    for call in ("rclpy.init", "rclpy.shutdown", "rclpy.try_shutdown"):
        where = sorted(name for name, tree in MODULES.items() if _called(tree, call))
        assert set(where) <= runner, f"{call} outside run_node_loop: {where}"
    assert _called(MODULES["nanopos_plant/nanopos_plant/nodes/common.py"], "rclpy.init")
    # every node module's entry point goes through it (the composed container included)
    for name, tree in MODULES.items():
        if "/nodes/" in name and any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body):
            # run_node: run_node_loop with a plain spin (common.py)
            assert _called(tree, "run_node_loop") or _called(tree, "run_node"), \
                f"{name}: main does not use run_node_loop"
    assert _called(MODULES["nanopos_bringup/nanopos_bringup/nodes/loop_node.py"], "run_node_loop")


def test_one_instability_message() -> None:
    """The closed-loop pole of a rejected change is formatted by `instability_reason` alone."""
    where = sorted(name for name, tree in MODULES.items()
                   if any("closed-loop pole at" in s for s in _strings(tree)))
    assert where == ["nanopos_control/nanopos_control/analysis/measures.py"], where


def test_class_names_are_distinct() -> None:
    defined: dict[str, list[str]] = defaultdict(list)
    for name, tree in MODULES.items():
        for n in ast.walk(tree):
            if isinstance(n, ast.ClassDef):
                defined[n.name].append(name)
    twice = {cls: where for cls, where in defined.items() if len(where) > 1}
    assert not twice, twice
