"""What a benchmark result names as its commit."""

import re
import subprocess

from benchmarks import common


def test_commit_from_the_environment_wins(monkeypatch):
    monkeypatch.setenv("MJX_PIH_COMMIT", "abc1234")
    assert common.default_commit() == "abc1234"


def test_commit_from_the_checkout(monkeypatch):
    """Without $MJX_PIH_COMMIT a run in a git checkout names its HEAD (+dirty if edited)."""
    monkeypatch.delenv("MJX_PIH_COMMIT", raising=False)
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        assert common.default_commit() == "unknown"
        return
    assert re.fullmatch(re.escape(head) + r"(\+dirty)?", common.default_commit())


def test_commit_outside_git_is_unknown(monkeypatch, tmp_path):
    monkeypatch.delenv("MJX_PIH_COMMIT", raising=False)
    monkeypatch.setattr(common.os.path, "abspath", lambda _: str(tmp_path / "b" / "common.py"))
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    assert common.default_commit() == "unknown"
