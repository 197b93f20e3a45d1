"""What every benchmark result records, and how it is written."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import jax


def default_commit() -> str:
    """The commit a result names: $MJX_PIH_COMMIT (the device machine has no .git), else this
    checkout's HEAD, with "+dirty" when tracked files differ from it; "unknown" outside git."""
    if os.environ.get("MJX_PIH_COMMIT"):
        return os.environ["MJX_PIH_COMMIT"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=root,
                               check=False).returncode
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def command_line(module: str, argv) -> str:
    """The command that ran ``module`` with ``argv`` (None: this process's arguments)."""
    return " ".join([f"python -m {module}", *(sys.argv[1:] if argv is None else argv)])


def run_header(benchmark: str, module: str, argv, commit: str) -> dict:
    """Device, versions, commit and command of a benchmark run."""
    device = jax.devices()[0]
    return {
        "benchmark": benchmark,
        "device": device.device_kind,
        "platform": device.platform,
        "host": platform.node(),
        "jax": jax.__version__,
        "mujoco": _version("mujoco"),
        "mujoco_mjx": _version("mujoco-mjx"),
        "commit": commit,
        "command": command_line(module, argv),
    }


def write_result(path: str, result: dict) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"  # a crash while writing leaves the last complete file in place
    with open(tmp, "w") as f:
        json.dump(result, f, indent=2)
    os.replace(tmp, path)
    print(f"wrote {path}")


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"
