"""The documentation that is generated from code is current."""

from __future__ import annotations

from fso_testutil import REPO

from fso_ros.config import PARAMETERS, parameter_table_markdown


def test_parameter_table_in_docs_is_current() -> None:
    text = (REPO / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert parameter_table_markdown() in text
    for name in PARAMETERS:
        assert f"`{name}`" in text
