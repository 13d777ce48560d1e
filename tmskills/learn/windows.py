"""How skills become batches: sliding windows for training, padded whole skills otherwise.

Training sees windows of ``window`` steps; prediction runs the causal model over the whole
skill in one pass, where only the skill's first steps see zero-padded history. So that the
two agree, a window that starts inside a skill is scored only from step ``warmup_steps =
receptive_field - 1`` on (every scored output then sees real history, exactly as in the
whole-skill pass), while a window that starts at the skill's start is scored from step 0
(its zero padding is the same one the whole-skill pass sees). For the TCN each scored
output is therefore identical to the whole-skill output; for the LSTM/GRU the same steps
are a burn-in of the hidden state.

Windows are gathered by index from one flat tensor per batch and shuffled with a seeded
``torch.Generator``: the same determinism as a DataLoader with a generator, without a
Python call per window.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import overload

import numpy as np
import torch

from tmskills.errors import UserError


def window_offsets(n_steps: int, window: int, stride: int) -> np.ndarray:
    """Start steps of the windows over one skill; the last window ends at the skill's end."""
    if n_steps <= window:
        return np.zeros(1, dtype=np.int64)
    starts = np.arange(0, n_steps - window + 1, stride)
    return starts if starts[-1] == n_steps - window else np.append(starts, n_steps - window)


class WindowSet:
    """All training windows of a list of skills, gathered from one flat array per batch.

    Each skill is given as (features (N, F), static (S,), label (N,)); skills shorter than
    a window are zero-padded at the end and the padding is masked out.
    """

    def __init__(self, skills, window: int, stride: int, warmup_steps: int):
        if window <= warmup_steps:
            raise UserError(f"window ({window}) must exceed the receptive field ({warmup_steps + 1})")
        feats, labels, starts, masks, owner = [], [], [], [], []
        base, steps = 0, np.arange(window)
        for i, (x, _, y) in enumerate(skills):
            n = len(x)
            feats += [x, np.zeros((window, x.shape[1]), np.float32)]
            labels += [y, np.zeros(window, np.float32)]
            for off in window_offsets(n, window, stride):
                starts.append(base + off)
                masks.append((steps < n - off) & ((steps >= warmup_steps) | (off == 0)))
                owner.append(i)
            base += n + window
        self.features = torch.from_numpy(np.concatenate(feats).astype(np.float32))
        self.labels = torch.from_numpy(np.concatenate(labels).astype(np.float32))
        self.static = torch.from_numpy(np.stack([s for _, s, _ in skills]).astype(np.float32))
        self.starts = torch.as_tensor(starts, dtype=torch.int64)
        self.mask = torch.from_numpy(np.stack(masks))
        self.owner = torch.as_tensor(owner, dtype=torch.int64)
        self.steps = torch.arange(window)

    def __len__(self) -> int:
        return len(self.starts)

    def batches(self, batch_size: int, generator: torch.Generator | None = None) -> Iterator[tuple[torch.Tensor, ...]]:
        """(features (B, W, F), static (B, S), label (B, W), mask (B, W)); shuffled if seeded."""
        order = torch.randperm(len(self), generator=generator) if generator is not None else torch.arange(len(self))
        for chunk in order.split(batch_size):
            idx = self.starts[chunk, None] + self.steps
            yield self.features[idx], self.static[self.owner[chunk]], self.labels[idx], self.mask[chunk]


@overload
def pad_sequences(
    features: list[np.ndarray], labels: list[np.ndarray]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...
@overload
def pad_sequences(features: list[np.ndarray], labels: None = None) -> tuple[torch.Tensor, None, torch.Tensor]: ...
def pad_sequences(
    features: list[np.ndarray], labels: list[np.ndarray] | None = None
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Whole skills padded at the end to the longest: (features, labels or None, mask)."""
    n_max = max(len(x) for x in features)
    x = np.zeros((len(features), n_max, features[0].shape[1]), np.float32)
    mask = np.zeros((len(features), n_max), bool)
    y = np.zeros((len(features), n_max), np.float32) if labels is not None else None
    for i, f in enumerate(features):
        x[i, : len(f)] = f
        mask[i, : len(f)] = True
        if y is not None and labels is not None:  # y exists where labels do
            y[i, : len(f)] = labels[i]
    return torch.from_numpy(x), None if y is None else torch.from_numpy(y), torch.from_numpy(mask)
