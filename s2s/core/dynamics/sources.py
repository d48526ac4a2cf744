"""Several datasets as one training set: their steps side by side, each source's episodes split on its own.

Episode ids are shifted so they stay unique across sources (source k's episodes come after source k-1's),
and each source is split into training and validation episodes exactly as if it were distilled alone with
the same seed — so the first dataset's validation windows, the ones the model's headline metrics are
measured on, do not change when policy data is added beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from s2s.core.dynamics.windows import Steps, split_episodes


@dataclass(frozen=True)
class Sources:
    """``steps`` of every source; ``first_episode [S]``: each source's first (shifted) episode id;
    ``train`` / ``val``: per source, its shifted training and validation episode ids."""

    steps: Steps
    first_episode: list[int]
    train: list[np.ndarray]
    val: list[np.ndarray]

    @property
    def train_episodes(self) -> np.ndarray:
        return np.concatenate(self.train)

    @property
    def val_episodes(self) -> np.ndarray:
        return np.concatenate(self.val)

    def source_of(self, episodes: np.ndarray) -> np.ndarray:
        """``[N]`` index of the source each of ``episodes [N]`` (shifted ids) belongs to."""
        # side="right": a source without episodes shares its first id with the next one, which owns it.
        return np.searchsorted(np.asarray(self.first_episode), episodes, side="right") - 1


def combine(tables: list[pa.Table], validation: float, seed: int) -> Sources:
    """The sources' tables (dataset schema) as one :class:`Sources`, split with ``seed``."""
    shifted, firsts, train, val, offset = [], [], [], [], 0
    for table in tables:
        steps = Steps.from_table(table)
        tr, va = split_episodes(steps, validation, seed)
        low = int(steps.episode.min()) if len(steps.episode) else 0
        shift = offset - low  # this source's episodes start at ``offset``
        firsts.append(offset)
        train.append(tr + shift)
        val.append(va + shift)
        episodes = table.column("episode")
        shifted.append(table.set_column(table.schema.get_field_index("episode"), "episode",
                                        pc.add(episodes, pa.scalar(shift, episodes.type))))
        offset += int(steps.episode.max()) - low + 1 if len(steps.episode) else 0
    merged = pa.concat_tables([t.select(shifted[0].column_names) for t in shifted])
    return Sources(Steps.from_table(merged), firsts, train, val)
