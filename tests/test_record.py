"""The results of record: the index resolves in its files, the README shows it, files name devices."""

import glob
import json
import os

import pytest

from benchmarks import record

RECORD = os.path.dirname(record.INDEX)


@pytest.fixture(scope="module")
def records():
    return record.rows()


def test_every_index_row_resolves_in_its_file(records):
    with open(record.INDEX) as f:
        index = json.load(f)
    assert len(records) == len(index["rows"]) > 0
    for r in records:
        values = r["value"] if isinstance(r["value"], list) else [r["value"]]
        assert all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values), r
        # a row over several files joins theirs: every file must name its own
        assert "?" not in r["device"].split(" + ") + r["commit"].split(" + "), r["claim"]


def test_readme_table_is_the_rendered_record(records):
    assert record.readme_table() == record.table(records), (
        "README's record table is stale: run python -m benchmarks.record --readme")


def test_every_record_file_names_its_device():
    files = [p for p in glob.glob(os.path.join(RECORD, "**", "*.json"), recursive=True)
             if p != record.INDEX]
    assert files
    for path in files:
        data = record.load(path)
        # an analysis of other result files names each source's device instead
        devices = [data.get("device")] if "device" in data else [
            entry.get("device") for entry in data.get("results", {}).values()]
        assert devices and all(devices), f"{os.path.relpath(path, RECORD)} names no device"


def test_every_record_log_names_its_device():
    logs = glob.glob(os.path.join(RECORD, "**", "*.log"), recursive=True)
    assert logs
    for path in logs:
        with open(path) as f:
            head = f.read(4096)  # the device line comes before the first iteration
        assert "device " in head or "NVIDIA" in head, f"{os.path.relpath(path, RECORD)} names no device"


def test_a_path_that_misses_names_the_row_and_the_step(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps({"device": "cpu", "a": [{"k": 1}, {"k": 2}]}))
    row = {"claim": "c", "paper": "—", "file": "r.json", "format": "count"}
    for path, message in ((["b"], "no 'b'"), (["a", {"k": 3}], "matches 0"),
                          (["a", "#", "x"], "no 'x'")):
        (tmp_path / "index.json").write_text(json.dumps({"rows": [{**row, "paths": [path]}]}))
        with pytest.raises(record.RecordError, match=message):
            record.rows(str(tmp_path / "index.json"))
    (tmp_path / "index.json").write_text(json.dumps(
        {"rows": [{**row, "format": "fraction", "paths": [["a", 1, "k"], ["a", "#"]]}]}))
    assert record.rows(str(tmp_path / "index.json"))[0]["measured"] == "2 of 2"


def test_cli_prints_the_table_and_names_a_missing_file(tmp_path, capsys):
    assert record.main([]) == 0
    assert capsys.readouterr().out.strip() == record.table(record.rows())
    (tmp_path / "index.json").write_text(json.dumps({"rows": [
        {"claim": "c", "paper": "—", "file": "absent.json", "format": "count", "paths": [[]]}]}))
    assert record.main(["--index", str(tmp_path / "index.json")]) == 2
    assert "absent.json" in capsys.readouterr().err


def test_hand_typed_steps_and_instance_must_agree_with_the_file(tmp_path):
    """A row's steps and instance are checked against what its file says: a curve's index,
    a claim row's own fields, the file's step budget."""
    (tmp_path / "r.json").write_text(json.dumps({
        "device": "cpu", "commit": "c", "adapt_steps": 150,
        "curve": {"mean": [0.5] * 150},
        "claims": [{"claim": "x", "instance": "best", "steps": 100, "measured": 0.9}]}))
    row = {"claim": "c", "paper": "—", "file": "r.json", "format": "percent"}

    def check(**fields):
        (tmp_path / "index.json").write_text(json.dumps({"rows": [{**row, **fields}]}))
        return record.rows(str(tmp_path / "index.json"))

    assert check(paths=[["curve", "mean", 99]], steps=100)
    with pytest.raises(record.RecordError, match="steps 150.*says 100"):
        check(paths=[["curve", "mean", 99]], steps=150)
    assert check(paths=[["claims", {"claim": "x"}, "measured"]], steps=100, instance="best")
    with pytest.raises(record.RecordError, match="instance 'final'.*says 'best'"):
        check(paths=[["claims", {"claim": "x"}, "measured"]], steps=100, instance="final")
    with pytest.raises(record.RecordError, match="steps 100.*says 150"):
        check(paths=[["adapt_steps"]], steps=100)
    assert check(paths=[["adapt_steps"]], format="count")  # no steps typed: nothing to check


def test_a_row_over_several_files_reads_each_and_shows_them_file_by_file(tmp_path):
    for seed, (a, b) in enumerate(((0.5, 0.25), (1.0, 0.75))):
        (tmp_path / "d").mkdir(exist_ok=True)
        (tmp_path / "d" / f"s{seed}.json").write_text(json.dumps(
            {"device": f"dev{seed}", "commit": "c", "command": f"cmd {seed}", "x": a, "y": b}))
    row = {"claim": "c", "paper": "—", "files": ["d/s0.json", "d/s1.json"],
           "paths": [["x"], ["y"]], "format": "percent"}
    (tmp_path / "index.json").write_text(json.dumps({"rows": [row]}))
    (out,) = record.rows(str(tmp_path / "index.json"))
    assert out["value"] == [0.5, 0.25, 1.0, 0.75]
    assert out["measured"] == "50.0 % / 25.0 %, 100.0 % / 75.0 %"
    assert out["device"] == "dev0 + dev1" and out["command"] == ["cmd 0", "cmd 1"]
    assert "[s{0,1}.json](benchmarks/results/record/d/)" in record.table([out])
    for bad, message in (({"file": "d/s0.json"}, "one 'file' or a non-empty 'files'"),
                         ({"files": ["d/s0.json", "d/s0.json"]}, "distinct files"),
                         ({"device_from": ["d/s0.json"]}, "drop 'device_from'")):
        (tmp_path / "index.json").write_text(json.dumps({"rows": [{**row, **bad}]}))
        with pytest.raises(record.RecordError, match=message):
            record.rows(str(tmp_path / "index.json"))
    # files of two folders: a link each
    assert record._link({"files": ["a/x.json", "b/x.json"]}) == (
        "[x.json](benchmarks/results/record/a/x.json), "
        "[x.json](benchmarks/results/record/b/x.json)")
