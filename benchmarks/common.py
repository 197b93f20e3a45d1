"""What every benchmark result records, and how it is written."""

from __future__ import annotations

import json
import os
import platform
import sys

import jax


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
