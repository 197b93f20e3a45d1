"""Docstrings that point at docs/decisions.md name a section that exists there."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# `docs/decisions.md, "Section"` (a prefix of the section's heading), across line breaks
REFERENCE = re.compile(r'docs/decisions\.md,\s+"([^"]+)"')


def _sources():
    for top in ("mjx_pih", "benchmarks"):
        for folder, _, files in os.walk(os.path.join(ROOT, top)):
            for name in files:
                if name.endswith(".py"):
                    yield os.path.join(folder, name)


def test_every_decisions_reference_names_a_section():
    with open(os.path.join(ROOT, "docs", "decisions.md")) as f:
        headings = [line[3:].strip() for line in f if line.startswith("## ")]
    references, missing = 0, []
    for path in _sources():
        with open(path) as f:
            for section in REFERENCE.findall(f.read()):
                section = " ".join(section.split())  # a docstring may wrap the name
                references += 1
                if not any(h.startswith(section.rstrip(".")) for h in headings):
                    missing.append(f"{os.path.relpath(path, ROOT)}: {section!r}")
    assert references > 0, "no references found: the pattern no longer matches the code"
    assert not missing, f"no such section in docs/decisions.md: {missing}"
