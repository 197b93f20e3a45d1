"""The results of record: one row per claim, each value read from the file that measured it.

``benchmarks/results/record/index.json`` lists the rows: the claim, the paper's number, the
result file (under ``results/record/``; or ``files``, one per seed, each holding the same
paths) and where in it the value stands. Device, commit and
command come from the file's own header (``common.run_header``), so nothing is copied by
hand. The README's results table is rendered from it, and a test checks that they agree.

  python -m benchmarks.record              # print the table
  python -m benchmarks.record --readme     # rewrite the README's table in place
  python -m benchmarks.record --json       # every row with its value, device, commit, command
"""

from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
INDEX = os.path.join(ROOT, "benchmarks", "results", "record", "index.json")
README = os.path.join(ROOT, "README.md")
BEGIN, END = "<!-- record:begin -->", "<!-- record:end -->"
FORMATS = ("percent", "ratio", "seconds", "ms", "steps", "count", "rate", "fraction")


class RecordError(ValueError):
    """An index row that does not resolve in its result file."""


def resolve(data, path: list):
    """Follow ``path`` into ``data``: keys, list indices, ``{field: value}`` to pick the
    one list element whose fields match, or ``"#"`` for the length of the list there."""
    node = data
    for step in path:
        if step == "#":
            if not isinstance(node, list):
                raise RecordError("'#' (a length) asked of something that is not a list")
            node = len(node)
        elif isinstance(step, dict):
            if not isinstance(node, list):
                raise RecordError(f"{step} asked of something that is not a list")
            matches = [x for x in node if all(x.get(k) == v for k, v in step.items())]
            if len(matches) != 1:
                raise RecordError(f"{step} matches {len(matches)} elements, not one")
            node = matches[0]
        else:
            try:
                node = node[step]
            except (KeyError, IndexError, TypeError):
                raise RecordError(f"no {step!r} in the result at this point") from None
    return node


def derived(data: dict, path: list) -> dict:
    """The steps and instance a path's value stands at, where the file says so itself: a
    curve's index, a claim row's own fields, the file's step budget, its export's snapshot."""
    out = {}
    if len(path) >= 2 and path[-2] == "mean" and isinstance(path[-1], int):
        out["steps"] = path[-1] + 1 if path[-1] >= 0 else len(resolve(data, path[:-1]))
    if path and path[0] == "claims":
        claim = resolve(data, path[:2])
        out.setdefault("instance", claim.get("instance", "final"))
        if "steps" in claim:
            out.setdefault("steps", claim["steps"])
        return out
    for field in ("steps", "adapt_steps"):
        if isinstance(data.get(field), int):
            out.setdefault("steps", data[field])
            break
    export = data.get("export_dir") or data.get("export")
    if isinstance(export, str):
        wheres = [export, os.path.join(ROOT, export)]
        if "benchmarks/" in export:  # an absolute path on the machine that measured it
            wheres.append(os.path.join(ROOT, export[export.index("benchmarks/"):]))
        for where in wheres:
            manifest = os.path.join(where, "manifest.json")
            if os.path.isfile(manifest):
                snapshot = load(manifest).get("checkpoint")
                if snapshot:
                    out["instance"] = snapshot
                break
    return out


def check_derived(row: dict, data: dict) -> None:
    """A row's hand-typed steps and instance must agree with what its file says."""
    for path in row["paths"]:
        for field, value in derived(data, path).items():
            if row.get(field) not in (None, "—") and row[field] != value:
                raise RecordError(f"{row['claim']}: the index says {field} {row[field]!r}, "
                                  f"{row['file']} says {value!r} at {path}")


def fmt(value, kind: str) -> str:
    """A value as the README shows it."""
    if kind == "fraction":  # [part, whole]: "2 of 4"
        if not (isinstance(value, list) and len(value) == 2):
            raise RecordError(f"format 'fraction' needs two paths (part, whole), got {value!r}")
        return f"{value[0]:,} of {value[1]:,}"
    if isinstance(value, list):
        return " / ".join(fmt(v, kind) for v in value)
    if kind == "percent":
        return f"{100 * value:.1f} %"
    if kind == "ratio":
        return f"{value:.2f}×"
    if kind == "seconds":
        return f"{value:.0f} s"
    if kind == "ms":
        return f"{value:.2f} ms"
    if kind == "rate":
        return f"{value / 1e3:.1f} k/s"
    return f"{value:,.0f}" if isinstance(value, (int, float)) else str(value)


def load(path: str) -> dict:
    """One result file."""
    with open(path) as f:
        return json.load(f)


def rows(index_path: str = INDEX) -> list[dict]:
    """Every index row with its measured value, device and commit read from its file.

    A row names one ``file``, or ``files`` (e.g. one per seed) that each hold its ``paths``:
    its value is then every file's values in order, shown file by file."""
    with open(index_path) as f:
        index = json.load(f)
    here = os.path.dirname(index_path)
    out = []
    for row in index["rows"]:
        if row.get("format") not in FORMATS:
            raise RecordError(f"{row['claim']}: format must be one of {FORMATS}")
        files = row["files"] if "files" in row else [row["file"]]
        if (not (isinstance(files, list) and files) or ("files" in row and "file" in row)
                or len(set(files)) != len(files)):
            raise RecordError(f"{row['claim']}: give one 'file' or a non-empty 'files' list "
                              "of distinct files")
        if "files" in row and "device_from" in row:
            raise RecordError(f"{row['claim']}: 'files' rows name their devices themselves; "
                              "drop 'device_from'")
        groups, sources = [], []
        for name in files:
            data = load(os.path.join(here, name))
            try:
                groups.append([resolve(data, p) for p in row["paths"]])
            except RecordError as err:
                raise RecordError(f"{row['claim']}: {name}: {err}") from None
            check_derived({**row, "file": name}, data)
            sources.append(data)
        values = [v for group in groups for v in group]
        value = values[0] if len(values) == 1 else values
        if "device_from" in row:  # a merged value measured on several runs: name them all
            sources = [load(os.path.join(here, f)) for f in row["device_from"]]
        device, commit = (" + ".join(dict.fromkeys(d.get(k, "?") for d in sources))
                          for k in ("device", "commit"))
        commands = [d.get("command", "?") for d in sources]
        measured = ", ".join(fmt(g[0] if len(g) == 1 else g, row["format"]) for g in groups)
        out.append({**row, "value": value, "measured": measured, "device": device,
                    "commit": commit,
                    "command": commands[0] if len(commands) == 1 else commands})
    return out


def _link(row: dict) -> str:
    """The result file; for files of one folder one link to it, labelled ``a{0,1,2}.json``;
    else a link per file."""
    files = row.get("files", [row.get("file")])
    folders = {os.path.dirname(f) for f in files}
    if len(files) == 1 or len(folders) != 1:
        return ", ".join(f"[{os.path.basename(f)}](benchmarks/results/record/{f})"
                         for f in files)
    names = [os.path.basename(f) for f in files]
    head = os.path.commonprefix(names)
    tail = os.path.commonprefix([n[len(head):][::-1] for n in names])[::-1]
    label = f"{head}{{{','.join(n[len(head):len(n) - len(tail)] for n in names)}}}{tail}"
    return f"[{label}](benchmarks/results/record/{folders.pop()}/)"


def table(records: list[dict]) -> str:
    """The README's markdown table of the record."""
    lines = ["| claim | paper | ours | steps | instance | device | result file |",
             "| --- | --- | --- | ---: | --- | --- | --- |"]
    for r in records:
        lines.append(f"| {r['claim']} | {r['paper']} | {r['measured']} | "
                     f"{r.get('steps', '—')} | {r.get('instance', '—')} | {r['device']} | "
                     f"{_link(r)} |")
    return "\n".join(lines)


def readme_table(readme_path: str = README) -> str:
    """The table between the README's record markers."""
    with open(readme_path) as f:
        text = f.read()
    if BEGIN not in text or END not in text:
        raise RecordError(f"{readme_path} has no {BEGIN} … {END} block")
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip()


def write_readme(rendered: str, readme_path: str = README) -> None:
    with open(readme_path) as f:
        text = f.read()
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    with open(readme_path, "w") as f:
        f.write(f"{head}{BEGIN}\n{rendered}\n{END}{tail}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", action="store_true", help="rewrite the README's table")
    parser.add_argument("--json", action="store_true",
                        help="print every row with its value, device, commit and command as JSON")
    parser.add_argument("--index", default=INDEX, help="the index to read (default: %(default)s)")
    args = parser.parse_args(argv)
    try:
        records = rows(args.index)
        rendered = table(records)
    except (RecordError, OSError, KeyError, ValueError) as err:
        print(f"record: error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(records, indent=1, ensure_ascii=False))
    elif args.readme:
        write_readme(rendered)
        print(f"wrote the record table into {README}")
    else:
        print(rendered)
    return 0


if __name__ == "__main__":
    sys.exit(main())
