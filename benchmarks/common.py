"""What every benchmark result records, and how it is written (``mjx_pih.provenance``, with
the command named ``python -m <module>``)."""

from __future__ import annotations

import os

from mjx_pih import provenance
from mjx_pih.provenance import default_commit
from mjx_pih.provenance import write_json as write_result

__all__ = ["check_exports", "command_line", "default_commit", "run_header", "write_result"]


def command_line(module: str, argv) -> str:
    """The command that ran ``module`` with ``argv`` (None: this process's arguments)."""
    return provenance.command_line(f"python -m {module}", argv)


def run_header(benchmark: str, module: str, argv, commit: str) -> dict:
    """Device, versions, commit and command of a benchmark run."""
    return provenance.run_header(benchmark, command_line(module, argv), commit)


def check_at_least(parser, args, low, *names: str) -> None:
    """``parser.error`` (one line, exit 2) for the first of the arguments ``names`` (their
    dest names) below ``low``; a list argument must hold no value below it."""
    for name in names:
        value = getattr(args, name)
        if any(v < low for v in (value if isinstance(value, (list, tuple)) else [value])):
            parser.error(f"--{name.replace('_', '-')} must be >= {low}, got {value}")


def check_exports(parser, exports) -> None:
    """``parser.error`` (one line, exit 2) for the first of ``exports`` that is not an export
    directory (``mjx-pih-export``: a ``manifest.json`` in it), before anything is loaded."""
    for export in exports:
        if not os.path.isfile(os.path.join(export, "manifest.json")):
            parser.error(f"{export} is not an export directory (no manifest.json)")
