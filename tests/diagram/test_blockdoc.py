"""docs/blocks.md is the generated block reference, and every block documents its parameters."""

from pathlib import Path

import pytest

from runner.diagram.blockdoc import reference_page
from runner.diagram.registry import library

ROOT = Path(__file__).resolve().parents[2]


def test_docs_blocks_md_is_current():
    assert (ROOT / "docs" / "blocks.md").read_text() == reference_page(), \
        "regenerate with: python -m runner.diagram.blockdoc > docs/blocks.md"


@pytest.mark.parametrize("name", sorted(library()))
def test_every_block_has_a_docstring_and_described_parameters(name):
    cls = library()[name]
    assert (cls.__doc__ or "").strip(), f"{name} has no docstring"
    for pname, spec in cls.all_parameters().items():
        assert spec.description, f"{name}.{pname} has no description"
