"""No private attribute read across modules (issue 22 item 4), checked on the source of src/
(not the tests) with the AST, no ROS.

A module may use `_name` only where it defines it itself: on `self`/`cls`/`super()`, or on another
object when the same module defines `_name` (a class of its own, a module-level name). Anything
else is a reach into another module's internals and fails:
- `obj._name`, `getattr(obj, "_name")` where this module does not define `_name`;
- `from module import _name`;
- `self._name` where nothing in src/ defines `_name` (a private attribute of a library's base class).
A public property or function of the owning module is the way in. The allow-list below holds the
few library internals we must reach, each with the reason.

Limit: the check goes by attribute name, not by type (no inference): a module that defines `_x`
itself may still read another class's `_x` unnoticed.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

# (module relative to src/, the attribute): why it has to be reached
ALLOWED = {
    ("nanopos_plant/nanopos_plant/nodes/startup.py", "_exit"):
        "os._exit: the standard library's documented exit without cleanup handlers (a signal before "
        "any ROS context exists, the last step after shutdown); public despite the underscore",
    ("nanopos_tools/nanopos_tools/cli/daemon_server.py", "_exit"):
        "os._exit, as in startup.py: the daemon ends without interpreter finalisation after its rclpy context",
    ("nanopos_plant/nanopos_plant/nodes/common.py", "_parameter_overrides"):
        "rclpy.node.Node keeps the command line's and parameter files' values there and has no public "
        "accessor: needed to tell a use_sim_time (or a YAML-boolean string) the user gave from the default",
    ("nanopos_plant/nanopos_plant/compiled.py", "_get_wrapper_address"):
        "numba has no public way to get a compiled function's C entry address for a signature; its "
        "first-class function type uses this one (numba/experimental/function_type.py)",
    ("nanopos_plant/nanopos_plant/compiled.py", "_get_jit_address"):
        "as _get_wrapper_address: the numba-callconv entry address of the same compiled function",
    ("nanopos_plant/nanopos_plant/compiled.py", "_getvalue"):
        "numba's cgutils struct proxy: its documented way (in numba's own extension examples) to turn "
        "the built struct into the LLVM value an intrinsic returns",
    ("nanopos_tools/nanopos_tools/nodes/recorder_node.py", "_parameter_overrides"):
        "as in common.py: the recorder's use_sim_time default (false) applies only when the user gave none",
}


@dataclass(frozen=True)
class Access:
    module: str
    line: int
    attribute: str
    code: str

    def __str__(self) -> str:
        return f"{self.module}:{self.line}: {self.code}"


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _defined_names(tree: ast.Module) -> set[str]:
    """Names a module defines: attributes it assigns (on any object), its functions and classes
    (also methods), names it binds, and setattr targets."""
    names: set[str] = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
            if isinstance(n.value, ast.Name) and n.value.id in ("self", "cls"):
                names.add(n.attr)
        elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            names.add(n.id)
        elif isinstance(n, ast.alias):
            names.add(n.asname or n.name.split(".")[0])
        elif (isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "setattr"
              and len(n.args) > 1 and isinstance(n.args[1], ast.Constant) and isinstance(n.args[1].value, str)):
            names.add(n.args[1].value)
    return names


def _own(node: ast.expr) -> bool:
    """`self`, `cls` or `super()`: the object's own attributes."""
    if isinstance(node, ast.Name):
        return node.id in ("self", "cls")
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "super"


def private_accesses(sources: dict[str, str]) -> list[Access]:
    """The private accesses across modules in `sources` (module name → its code)."""
    trees = {name: ast.parse(code, name) for name, code in sources.items()}
    defined = {name: _defined_names(tree) for name, tree in trees.items()}
    anywhere = set().union(*defined.values()) if defined else set()
    found: list[Access] = []
    for module, tree in trees.items():
        for n in ast.walk(tree):
            target: ast.expr | None = None
            attribute = ""
            if isinstance(n, ast.Attribute) and _private(n.attr):
                target, attribute = n.value, n.attr
            elif (isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
                  and n.func.id in ("getattr", "hasattr", "setattr", "delattr") and len(n.args) > 1
                  and isinstance(n.args[1], ast.Constant) and isinstance(n.args[1].value, str)
                  and _private(n.args[1].value)):
                target, attribute = n.args[0], n.args[1].value
            elif isinstance(n, ast.ImportFrom):
                for alias in n.names:
                    if _private(alias.name):
                        found.append(Access(module, n.lineno, alias.name, f"from {n.module} import {alias.name}"))
                continue
            if target is None:
                continue
            if _own(target):
                if attribute in anywhere:
                    continue  # ours (this class or a base class of ours)
            elif attribute in defined[module]:
                continue  # defined in this module
            if (module, attribute) not in ALLOWED:
                found.append(Access(module, n.lineno, attribute, ast.unparse(n)))
    return found


def _src_modules() -> dict[str, str]:
    modules = {}
    for path in sorted(SRC.glob("*/*/**/*.py")):
        rel = path.relative_to(SRC)
        if "test" in rel.parts[1:-1]:  # the packages' own tests may look inside
            continue
        modules[str(rel)] = path.read_text(encoding="utf-8")
    return modules


def test_the_check_finds_each_kind_of_reach() -> None:
    # the check itself, on the reaches issue 22 found (so the test below cannot pass vacuously)
    sources = {
        "plant/loop.py": "class ClosedLoop:\n    def __init__(self):\n        self._u_prev = 0.0\n",
        "plant/fast.py": "def run(loop):\n    return loop._u_prev + getattr(loop, '_u_prev')\n",
        "bringup/comp.py": "from plant.loop import _helper\n"
                           "class C:\n    def f(self):\n        return self.stage._applied, self._rclpy_thing\n",
        "plant/own.py": "class A:\n    def __init__(self):\n        self._x = 1\n"
                        "    def same(self, other):\n        return other._x + self._x + super()._x\n",
    }
    found = {(a.module, a.attribute, a.code) for a in private_accesses(sources)}
    assert found == {
        ("plant/fast.py", "_u_prev", "loop._u_prev"),
        ("plant/fast.py", "_u_prev", "getattr(loop, '_u_prev')"),
        ("bringup/comp.py", "_helper", "from plant.loop import _helper"),
        ("bringup/comp.py", "_applied", "self.stage._applied"),
        ("bringup/comp.py", "_rclpy_thing", "self._rclpy_thing"),  # defined nowhere: a library's
    }, found


def test_no_private_attribute_is_read_across_modules() -> None:
    modules = _src_modules()
    assert "nanopos_bringup/nanopos_bringup/composition.py" in modules and len(modules) > 50
    found = private_accesses(modules)
    assert not found, "private attributes reached across modules (add a public accessor):\n" + \
        "\n".join(str(a) for a in found)


def test_every_allowed_case_is_still_there() -> None:
    """An allow-list entry whose access is gone must go too (the list stays short and true)."""
    modules = _src_modules()
    for module, attribute in ALLOWED:
        assert module in modules, module
        tree = ast.parse(modules[module])
        used = any(isinstance(n, ast.Attribute) and n.attr == attribute for n in ast.walk(tree)) or any(
            isinstance(n, ast.Constant) and n.value == attribute for n in ast.walk(tree))
        assert used, f"{module}: {attribute} is allowed but no longer used"
