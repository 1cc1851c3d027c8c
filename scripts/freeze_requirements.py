"""Write requirements.txt from the venv: every distribution pip installed (dist-info), pinned
exactly. The ROS wheels also carry egg-info metadata of the ROS packages inside them
(rclpy, action_msgs, …); those are not on PyPI and are left out. Run with the venv's python."""
from __future__ import annotations

import importlib.metadata as metadata
from pathlib import Path

SKIP = {"pip", "setuptools", "wheel"}


def main() -> None:
    pins = {}
    for dist in metadata.distributions():
        path = getattr(dist, "_path", None)
        if path is None or not str(path).endswith(".dist-info"):
            continue
        name = dist.metadata["Name"]
        if name.lower() in SKIP:
            continue
        pins[name.lower()] = f"{name}=={dist.version}"
    out = Path(__file__).resolve().parents[1] / "requirements.txt"
    out.write_text("\n".join(pins[k] for k in sorted(pins)) + "\n", encoding="utf-8")
    print(f"wrote {len(pins)} pins to {out}")


if __name__ == "__main__":
    main()
