"""Training windows from a dataset: H steps of history plus the current action → the next delta.

For control step t of an episode (t ≥ H), the window holds history rows k = t-H+1 … t — the delta that
arrived at k, the velocities at k, the action applied at k-1 — the current action a_t, the surface at t,
and the target Δs_{t+1}. Windows never cross episodes. Splits are by episode, so overlapping windows of one
episode never land on both sides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from s2s.core import conventions as cv


@dataclass
class Steps:
    """Per-step arrays of a dataset, sorted by (episode, step).

    ``segment`` numbers the runs of consecutive steps: a new segment starts with each episode and after any
    missing step, so windows (built per segment) never bridge a gap in a user's logs.
    """

    episode: np.ndarray  # [N] int
    state: np.ndarray  # [N, 6] STATE layout, float64
    action: np.ndarray  # [N, 2] ACTION layout
    surface: np.ndarray  # [N] int
    layout: np.ndarray  # [N] str (object)
    segment: np.ndarray | None = None  # [N] int; None = one segment per episode

    def __post_init__(self) -> None:
        if self.segment is None:
            self.segment = self.episode

    @classmethod
    def from_table(cls, table: pa.Table) -> Steps:
        order = np.lexsort((table.column("step").to_numpy(), table.column("episode").to_numpy()))
        col = lambda name: table.column(name).to_numpy()[order]  # noqa: E731
        episode, step = col("episode").astype(np.int64), col("step").astype(np.int64)
        breaks = np.r_[True, (episode[1:] != episode[:-1]) | (step[1:] != step[:-1] + 1)]
        state = np.stack([col(n) for n in cv.STATE.names], axis=1).astype(np.float64)
        action = np.stack([col("tau"), col("delta")], axis=1).astype(np.float64)
        layout = np.asarray(table.column("layout").to_pylist(), dtype=object)[order]
        return cls(episode, state, action, col("surface").astype(np.int64), layout, np.cumsum(breaks))


@dataclass
class Windows:
    """Features for every step and the end index ``t`` of every usable window."""

    history_rows: np.ndarray  # [N, 11] HISTORY layout per step k (row 0 of an episode is never used)
    next_delta: np.ndarray  # [N, 6] Δs_{k+1} (the last row of an episode is never used)
    steps: Steps
    ends: np.ndarray  # [W] window end indices t into the step arrays
    horizon: int  # H

    @classmethod
    def build(cls, steps: Steps, horizon: int, rollout: int = 1) -> Windows:
        """Windows whose history and next ``rollout`` targets lie inside one episode."""
        n = len(steps.episode)
        delta_in = np.zeros((n, 6))  # rows across a segment start are never read
        delta_in[1:] = cv.body_delta(steps.state[:-1], steps.state[1:])  # arrived at k (from k-1)
        prev_action = np.zeros((n, 2))
        prev_action[1:] = steps.action[:-1]
        history_rows = np.concatenate([delta_in, steps.state[:, cv.BODY_VELOCITY], prev_action], axis=1)
        next_delta = np.zeros((n, 6))
        next_delta[:-1] = delta_in[1:]
        # Position of each step within its segment (episode, or run without gaps), and the segment's length.
        starts = np.flatnonzero(np.r_[True, steps.segment[1:] != steps.segment[:-1]])
        lengths = np.diff(np.r_[starts, n])
        pos = np.arange(n) - np.repeat(starts, lengths)
        length = np.repeat(lengths, lengths)
        ends = np.flatnonzero((pos >= horizon) & (pos + rollout <= length - 1))
        return cls(history_rows, next_delta, steps, ends, horizon)

    def subset(self, mask: np.ndarray) -> Windows:
        return Windows(self.history_rows, self.next_delta, self.steps, self.ends[mask], self.horizon)

    def with_rollout(self, rollout: int) -> Windows:
        """The windows that also have ``rollout`` logged steps after them in the same segment."""
        seg = self.steps.segment
        last = np.minimum(self.ends + rollout, len(seg) - 1)
        return self.subset((self.ends + rollout < len(seg)) & (seg[last] == seg[self.ends]))

    def __len__(self) -> int:
        return len(self.ends)

    def gather(self, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``history [B, H, 11]``, ``action [B, 2]``, ``surface [B]``, ``target [B, 6]`` for window ends."""
        idx = ends[:, None] + np.arange(-self.horizon + 1, 1)[None, :]
        return (self.history_rows[idx], self.steps.action[ends], self.steps.surface[ends],
                self.next_delta[ends])

    def on_surface(self, surface: int, rollout: int = 1) -> np.ndarray:
        """Mask of windows whose whole history and next ``rollout`` steps are on one surface."""
        s = self.steps.surface
        idx = self.ends[:, None] + np.arange(-self.horizon + 1, rollout + 1)[None, :]
        return (s[idx] == surface).all(axis=1)

    def in_episodes(self, episodes: np.ndarray) -> np.ndarray:
        return np.isin(self.steps.episode[self.ends], episodes)


def split_episodes(steps: Steps, validation: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Episode ids cut into (train, validation) with ``seed``, stratified by layout so every layout with two
    or more episodes has some of each on both sides."""
    rng = np.random.default_rng(seed)
    first = np.flatnonzero(np.r_[True, steps.episode[1:] != steps.episode[:-1]])
    train, val = [], []
    for layout in sorted(set(steps.layout[first])):
        ids = np.unique(steps.episode[first][steps.layout[first] == layout])
        rng.shuffle(ids)
        n_val = max(1, int(round(len(ids) * validation))) if len(ids) > 1 else 0
        val += list(ids[:n_val])
        train += list(ids[n_val:])
    return np.sort(np.array(train, dtype=np.int64)), np.sort(np.array(val, dtype=np.int64))
