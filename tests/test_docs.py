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
