"""The configuration examples in the documentation load as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ncs.config.loading import load_config

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
EXAMPLES = [(path.name, i, block) for path in DOCS
            for i, block in enumerate(re.findall(r"```toml\n(.*?)```", path.read_text(), re.S))]


def test_the_docs_have_toml_examples() -> None:
    assert EXAMPLES


@pytest.mark.parametrize(("name", "index", "block"), EXAMPLES, ids=[f"{n}-{i}" for n, i, _ in EXAMPLES])
def test_toml_example_loads(tmp_path: Path, name: str, index: int, block: str) -> None:
    path = tmp_path / "example.toml"
    path.write_text(block)
    load_config(path)
