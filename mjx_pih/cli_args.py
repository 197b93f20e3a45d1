"""Checks of command-line arguments shared by the console scripts (no jax: the deploy CLI
uses them): bounded numbers as argparse types, output paths checked before the long part."""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile


def parse_arguments(parser: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, but ``--opt=--`` is an error naming ``--opt``: argparse
    drops the ``--`` as its separator and hands the option an empty list, past its type."""
    for token in sys.argv[1:] if argv is None else argv:
        name, sep, value = str(token).partition("=")
        if sep and name.startswith("--") and value == "--":
            parser.error(f"argument {name}: expected a value, got '--'")
    return parser.parse_args(argv)


def bounded_int(low: int, high: int):
    """argparse type: an integer in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is not in [{low}, {high}]")
        return value

    parse.__name__ = "integer"
    return parse


def positive_float(high: float):
    """argparse type: a finite number in (0, high]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and 0 < value <= high):
            raise argparse.ArgumentTypeError(f"{text} is not a finite number in (0, {high}]")
        return value

    parse.__name__ = "number"
    return parse


def _writable_dir(directory: str) -> str | None:
    """None if files can be created in ``directory`` (made if missing), else why not."""
    existing = directory
    while not os.path.exists(existing):
        parent = os.path.dirname(existing)
        if parent == existing:
            break
        existing = parent
    if not os.path.isdir(existing):
        return f"{existing} is not a directory"
    if existing == directory:
        try:  # the real test: permissions, read-only mounts and ACLs all show here
            with tempfile.TemporaryFile(dir=directory):
                pass
        except OSError as err:
            return f"cannot write into {directory}: {err.strerror}"
    elif not os.access(existing, os.W_OK | os.X_OK):
        return f"cannot create {directory}: {existing} is not writable"
    return None


def output_file_problem(path: str, force: bool) -> str | None:
    """None if ``path`` can be written as a new file (or replaced, with ``force``)."""
    path = os.path.abspath(path)
    if os.path.isdir(path):
        return f"{path} is a directory"
    if os.path.lexists(path) and not force:
        return f"{path} already exists; pass --force to replace it"
    return _writable_dir(os.path.dirname(path))


def output_dir_problem(path: str, force: bool = False, marker: str | None = None) -> str | None:
    """None if ``path`` can receive outputs; one already holding ``marker`` needs ``force``."""
    path = os.path.abspath(path)
    if os.path.lexists(path) and not os.path.isdir(path):
        return f"{path} exists and is not a directory"
    if marker is not None and os.path.exists(os.path.join(path, marker)) and not force:
        return f"{path} already holds {marker}; pass --force to replace it"
    return _writable_dir(path)


def write_text_atomically(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file beside it (no half-written file)."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.tmp-", dir=directory)
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.fchmod(fd, 0o666 & ~mask)  # as open() would make it, not mkstemp's 0600
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
