"""Message definitions and RIHS01 type hashes without ROS: a rosbags Kilted type store extended with
the interfaces found on disk (nanopos_msgs and any other package's `share/<pkg>/msg/<Type>.msg`).

The hash rosbags computes from a registered `.msg` equals the one rosidl generates into
`share/<pkg>/msg/<Type>.json` (a test checks it), so bags written with it carry the same
`type_description_hash` a rosbag2 recorder would write.
"""
from __future__ import annotations

import functools
import os
import re
from collections.abc import Iterable
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

_REPO_ROOT = Path(__file__).resolve().parents[4]
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z_][\w/]*)")
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}


def normalize_type(name: str) -> str:
    """'nanopos_msgs/ReferenceFrame' or 'nanopos_msgs/msg/ReferenceFrame' → 'nanopos_msgs/msg/ReferenceFrame'."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def interface_dirs() -> list[Path]:
    """Where `.msg` files are looked for: `share/` of every AMENT_PREFIX_PATH entry, then the source tree."""
    dirs = [Path(prefix) / "share" for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if prefix]
    dirs.append(_REPO_ROOT / "src")  # a checkout without install/: src/<pkg>/msg/<Type>.msg
    return [d for d in dirs if d.is_dir()]


def find_msg_file(type_name: str) -> Path | None:
    """The `.msg` file defining `pkg/msg/Type`, or None."""
    package, _, short = normalize_type(type_name).split("/")
    for base in interface_dirs():
        candidate = base / package / "msg" / f"{short}.msg"
        if candidate.is_file():
            return candidate
    return None


def _dependencies(text: str, package: str) -> set[str]:
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line.split()[0]:
            continue
        match = _FIELD_TYPE.match(line)
        if not match:
            continue
        base = match.group(1).split("[")[0]
        if base in _PRIMITIVES or len(line.split()) < 2 or "=" in line.split()[1]:
            continue
        if "/" not in base:
            base = "std_msgs/Header" if base == "Header" else f"{package}/{base}"
        deps.add(normalize_type(base))
    return deps


def ensure_types(typestore: Typestore, type_names: Iterable[str]) -> list[str]:
    """Register every named type (and what it depends on) that the store lacks, from `.msg` files.

    Returns the names that could not be found (a bag can still carry them: their definition is
    then taken from the bag's own schema records)."""
    missing: list[str] = []
    todo = [normalize_type(name) for name in type_names]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen or name in typestore.fielddefs:
            continue
        seen.add(name)
        path = find_msg_file(name)
        if path is None:
            missing.append(name)
            continue
        text = path.read_text()
        deps = _dependencies(text, name.split("/")[0])
        pending = [d for d in deps if d not in typestore.fielddefs and d not in seen]
        if pending:  # register dependencies first, then come back to this one
            seen.discard(name)
            todo.append(name)
            todo.extend(pending)
            continue
        typestore.register(get_types_from_msg(text, name))
    return missing


def register_msgdef(typestore: Typestore, type_name: str, msgdef: str) -> None:
    """Register a type from a bag's schema text (the concatenated rosbag2 `ros2msg` form)."""
    type_name = normalize_type(type_name)
    if type_name in typestore.fielddefs:
        return
    types = get_types_from_msg(msgdef, type_name)
    typestore.register({name: fields for name, fields in types.items() if name not in typestore.fielddefs})


@functools.lru_cache(maxsize=1)
def _base_store() -> Typestore:
    store = get_typestore(Stores.ROS2_KILTED)
    names = []
    for base in interface_dirs():
        for path in sorted((base / "nanopos_msgs" / "msg").glob("*.msg")):
            names.append(f"nanopos_msgs/msg/{path.stem}")
    ensure_types(store, names)
    return store


def typestore() -> Typestore:
    """A fresh Kilted type store with every nanopos_msgs type registered (copied, so a caller's
    registrations from bag schemas stay its own)."""
    base = _base_store()
    store = get_typestore(Stores.ROS2_KILTED)
    store.register({name: base.fielddefs[name] for name in base.fielddefs if name not in store.fielddefs})
    return store


def type_hash(store: Typestore, type_name: str) -> str:
    """RIHS01 hash of a registered type (what rosidl writes to `<Type>.json`)."""
    return store.hash_rihs01(normalize_type(type_name))


def message_definition(store: Typestore, type_name: str) -> str:
    """The rosbag2 `ros2msg` schema text of a registered type (with its dependencies)."""
    return store.generate_msgdef(normalize_type(type_name), ros_version=2)[0]
