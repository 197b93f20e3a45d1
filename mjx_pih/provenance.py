"""Where a result came from: commit, command, device and versions, and how it is written."""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


NOT_CODE = ("benchmarks/results", "*.md")  # edits here leave a run's code as committed


def default_commit() -> str:
    """The commit a result names: $MJX_PIH_COMMIT (the device machine has no .git), else this
    checkout's HEAD, with "+dirty" when tracked files differ from it or a Python file is
    untracked; "unknown" outside git.
    Result files and Markdown do not count: a benchmark that writes into the record leaves
    the code it ran as it was."""
    if os.environ.get("MJX_PIH_COMMIT"):
        return os.environ["MJX_PIH_COMMIT"]
    if not os.path.exists(os.path.join(ROOT, "pyproject.toml")):  # installed, not a checkout:
        return "unknown"  # an enclosing repository would be someone else's
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", ".",
                                *(f":(exclude){p}" for p in NOT_CODE)],
                               cwd=ROOT, check=False).returncode
        # a new module not yet added is code that ran, too
        dirty = dirty or subprocess.run(
            ["git", "ls-files", "--others", "--exclude-standard", "--", "*.py",
             *(f":(exclude){p}" for p in NOT_CODE)],
            cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def command_line(program: str, argv) -> str:
    """The command that ran ``program`` (e.g. ``mjx-pih-train``, ``python -m benchmarks.x``)
    with ``argv`` (None: this process's arguments), each argument quoted as a shell needs."""
    args = list(sys.argv[1:] if argv is None else argv)
    return " ".join([program, shlex.join(args)]) if args else program


def run_header(name: str, command: str, commit: str) -> dict:
    """Device, versions, commit and command of a run; ``name`` says what produced it."""
    import jax  # here: the rest of this module is needed before jax starts

    device = jax.devices()[0]
    return {
        "benchmark": name,
        "device": device.device_kind,
        "platform": device.platform,
        "host": platform.node(),
        "jax": jax.__version__,
        "mujoco": _version("mujoco"),
        "mujoco_mjx": _version("mujoco-mjx"),
        "commit": commit,
        "command": command,
    }


def write_json(path: str, data: dict) -> None:
    """Write ``data`` to ``path`` atomically (a crash leaves the last complete file) and say
    so on stdout."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)
    print(f"wrote {path}", flush=True)


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"
