"""What a benchmark result names as its commit."""

import re
import subprocess

from benchmarks import common
from mjx_pih import provenance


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


def test_dirty_means_code_not_results(monkeypatch, tmp_path):
    """A result file or a Markdown page written since HEAD leaves the commit clean; code
    does not."""
    monkeypatch.delenv("MJX_PIH_COMMIT", raising=False)
    monkeypatch.setattr(provenance, "ROOT", str(tmp_path))

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                       cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    files = {"code.py": "x = 1\n", "README.md": "a\n", "benchmarks/results/r.json": "{}\n",
             "pyproject.toml": "[project]\n"}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "c")
    head = common.default_commit()
    assert not head.endswith("+dirty")
    (tmp_path / "benchmarks/results/r.json").write_text('{"a": 1}\n')
    (tmp_path / "README.md").write_text("b\n")
    assert common.default_commit() == head
    (tmp_path / "benchmarks/results/new.py").write_text("")  # a result folder's: not code
    assert common.default_commit() == head
    (tmp_path / "new.py").write_text("y = 1\n")  # untracked code that may have run
    assert common.default_commit() == head + "+dirty"
    (tmp_path / "new.py").unlink()
    (tmp_path / "code.py").write_text("x = 2\n")
    assert common.default_commit() == head + "+dirty"


def test_an_installed_copy_does_not_take_the_enclosing_repositorys_commit(monkeypatch,
                                                                            tmp_path):
    """In site-packages of a lab's own repository, HEAD is the lab's, not this code's."""
    monkeypatch.delenv("MJX_PIH_COMMIT", raising=False)
    monkeypatch.setattr(provenance, "ROOT", str(tmp_path / "site-packages"))
    (tmp_path / "site-packages").mkdir()
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    assert common.default_commit() == "unknown"


def test_commit_outside_git_is_unknown(monkeypatch, tmp_path):
    monkeypatch.delenv("MJX_PIH_COMMIT", raising=False)
    monkeypatch.setattr(provenance, "ROOT", str(tmp_path))  # a folder outside any git checkout
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    assert common.default_commit() == "unknown"


def test_check_at_least_names_the_first_argument_below(capsys):
    import argparse

    import pytest

    parser = argparse.ArgumentParser(prog="bench")
    parser.add_argument("--trials", type=int, default=1)
    parser.add_argument("--budgets", type=int, nargs="+", default=[1000, 2000])
    common.check_at_least(parser, parser.parse_args([]), 1, "trials", "budgets")  # all fine
    for argv, said in ((["--trials", "0"], "--trials must be >= 1, got 0"),
                       (["--budgets", "5", "0"], "--budgets must be >= 1, got [5, 0]")):
        with pytest.raises(SystemExit) as info:
            common.check_at_least(parser, parser.parse_args(argv), 1, "trials", "budgets")
        assert info.value.code == 2
        assert capsys.readouterr().err.strip().endswith(f"bench: error: {said}")
