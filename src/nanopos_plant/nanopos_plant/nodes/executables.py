"""Build step shared by the five packages' setup.py: a node executable lib/<pkg>/<exe> per module
nodes/<exe>_node.py, the minimal script of `startup.executable_script` (block SIGINT/SIGTERM, install
the handlers, import the node module, run its main) instead of a console_scripts entry point, whose
setuptools script first imported importlib.metadata and scanned the distributions' entry points —
~0.15-0.4 s after exec in which a SIGINT ended in a KeyboardInterrupt traceback (issue 20 item 10).

setup.py loads this file by its path (the package need not be installed while it builds) and passes
`commands(...)` as cmdclass: `develop` (colcon build --symlink-install) and `install_scripts` (a plain
colcon build) write the scripts where the entry points' went (setup.cfg: $base/lib/<pkg>), with the
same #! line (the building Python, i.e. the venv's), and record them as installed files.
Stdlib only at import; setuptools is imported by `commands`.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType
from typing import Any

_STARTUP = Path(__file__).resolve().with_name("startup.py")


def _startup() -> ModuleType:
    """nanopos_plant.nodes.startup, loaded from its file (not through the package: while a package
    builds, nanopos_plant may not be importable)."""
    spec = importlib.util.spec_from_file_location("_nanopos_startup_for_build", _STARTUP)
    assert spec is not None and spec.loader is not None, _STARTUP
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def node_modules(package: str, nodes_dir: Path) -> dict[str, str]:
    """{executable: module} for every nodes/<executable>_node.py of `package`."""
    return {path.stem[:-len("_node")]: f"{package}.nodes.{path.stem}"
            for path in sorted(Path(nodes_dir).glob("*_node.py"))}


ENV = "/usr/bin/env"
BLOCK_SIGNALS = "--block-signal=INT,TERM"


def env_blocks_signals(env: str = ENV) -> bool:
    """`env` is GNU env >= 8.31, which can block signals for the command it execs (`--block-signal`)."""
    import subprocess

    try:
        return subprocess.run([env, BLOCK_SIGNALS, "true"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def shebang(plain: str, env_ok: bool | None = None) -> str:
    """The #! line of a node executable, from setuptools' plain '#!<python>\n'. Where GNU env can block
    SIGINT/SIGTERM (`env -S --block-signal=INT,TERM <python>`), they are blocked from before Python starts:
    the mask survives exec, so a signal sent during Python's own start-up (interpreter, `site`, the .pth
    files, the ros_wheels bootstrapper's re-exec) waits for the node's handlers like one sent later
    (issue 20 item 10). The plain line where env cannot (another libc/coreutils), or the interpreter
    line has options or spaces that `env -S` would split differently."""
    line = plain.rstrip("\n")
    python = line.removeprefix("#!")
    if not line.startswith("#!") or not python.startswith("/") or any(c.isspace() for c in python):
        return plain
    if not (env_blocks_signals() if env_ok is None else env_ok):
        return plain
    return f"#!{ENV} -S {BLOCK_SIGNALS} {python}\n"


def interpreter(first_line: str) -> str:
    """The Python of a node executable's #! line (either form `shebang` writes)."""
    return first_line.removeprefix("#!").split()[-1]


def scripts(package: str, nodes_dir: Path, header: str) -> dict[str, str]:
    """{executable: full script text}; `header` is the #! line (with its newline)."""
    text = _startup().executable_script
    return {name: header + text(module) for name, module in node_modules(package, nodes_dir).items()}


def commands(package: str, nodes_dir: Path) -> dict[str, Any]:
    """setup(cmdclass=...) that installs the node executables of `package` (see the module docstring)."""
    from setuptools.command.develop import develop
    from setuptools.command.easy_install import ScriptWriter
    from setuptools.command.install_scripts import install_scripts

    def header() -> str:
        return shebang(str(ScriptWriter.get_header()))  # from '#!<sys.executable>\n', as the entry-point scripts had

    class Develop(develop):  # type: ignore[misc]
        def install_egg_scripts(self, dist: Any) -> None:
            super().install_egg_scripts(dist)
            if dist is self.dist and not self.exclude_scripts:
                for name, text in scripts(package, nodes_dir, header()).items():
                    self.write_script(name, text)  # into script_dir, recorded in the outputs

    class InstallScripts(install_scripts):  # type: ignore[misc]
        def run(self) -> None:
            super().run()
            for name, text in scripts(package, nodes_dir, header()).items():
                self.write_script(name, text)  # into install_dir, appended to outfiles (the record)

    return {"develop": Develop, "install_scripts": InstallScripts}
