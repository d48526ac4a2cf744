"""The format documents name everything the code writes (so they cannot silently drift)."""

from __future__ import annotations

from s2s.core.data.dataset import COLUMNS
from s2s.core.data.mcap_log import TOPICS
from tests.conftest import REPO


def test_datasets_doc_lists_every_column_and_topic() -> None:
    text = (REPO / "docs" / "datasets.md").read_text()
    for column in COLUMNS:
        assert f"`{column.name}`" in text, f"docs/datasets.md does not describe column {column.name}"
    for topic, schema in TOPICS.items():
        assert f"`{topic}`" in text and f"`{schema}`" in text, f"docs/datasets.md misses {topic}"


def test_results_doc_holds_every_table_as_generated() -> None:
    """docs/results.md's tables come from scripts/results.py (s2s report --paper), one block per table."""
    from s2s.core.report.tables import TABLES

    text = (REPO / "docs" / "results.md").read_text()
    begin, end = text.index("<!-- generated: begin"), text.index("<!-- generated: end -->")
    generated = text[begin:end]
    assert "by `python scripts/results.py --registry" in generated
    for table in TABLES:
        if table.made_by == "reproduce":  # the study's tables; the re-distillation rounds are docs/dagger.md's
            assert f"### {table.key}:" in generated, f"docs/results.md lacks the generated {table.key} table"
    for figure in ("open-loop-horizon", "training-curves", "putnam-paths", "distance-travelled"):
        assert (REPO / "docs" / "results" / "figures" / f"{figure}.png").is_file()
