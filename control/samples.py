"""Training samples: data sets split into training and validation shards, read as batches.

Whole shards are held out for validation, so validation scenes are never trained on. The
labels of every set are held in memory; the images are read from the shards batch by batch.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from twin.pose import invert_difference
from twin.shards import DatasetError, Folder, Shards, open_shards


class Split:
    """Training and validation indices over several data sets, and their labels in memory.

    Args:
        folders: data set folders or URLs (all of one task and image size).
        val_fraction: share of each folder's shards held out (at least one when > 0).
        limit: keep at most this many training samples (a seeded random subset).
        seed: seed of that subset.
    """

    def __init__(
        self, folders: list[Folder], val_fraction: float, limit: int | None, seed: int
    ) -> None:
        self.sets: list[Shards] = [open_shards(f) for f in folders]
        sizes = {
            (s.manifest["width"], s.manifest["height"], s.manifest["views"]) for s in self.sets
        }
        if len(sizes) != 1:
            raise DatasetError(f"data sets of different image sizes or views: {sorted(sizes)}")
        self.width, self.height, self.views = sizes.pop()
        train, val = [], []
        base = 0
        for s in self.sets:
            n_shards = len(s.offsets) - 1
            n_val = math.ceil(val_fraction * n_shards) if val_fraction > 0 else 0
            if n_val >= n_shards and val_fraction > 0:
                n_val = n_shards - 1
            cut = int(s.offsets[n_shards - n_val])
            train.append(np.arange(0, cut) + base)
            val.append(np.arange(cut, len(s)) + base)
            base += len(s)
        self.train, self.val = np.concatenate(train), np.concatenate(val)
        if limit is not None and limit < len(self.train):
            self.train = np.sort(np.random.default_rng(seed).choice(self.train, limit, False))
        if len(self.train) == 0:
            raise DatasetError(f"no training samples in {', '.join(map(str, folders))}")
        self.offsets = np.cumsum([0] + [len(s) for s in self.sets])
        self.labels = np.concatenate([np.concatenate(s.labels) for s in self.sets])

    def batch(self, index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, V, H, W, 3) uint8 images and (B, L) float labels of global indices."""
        which = np.searchsorted(self.offsets, index, side="right") - 1
        images = np.empty((len(index), self.views, self.height, self.width, 3), np.uint8)
        for k in np.unique(which):
            rows = np.flatnonzero(which == k)
            images[rows] = self.sets[k].images_at(index[rows] - self.offsets[k])
        return torch.from_numpy(images), torch.from_numpy(self.labels[index])


def reverse(images: torch.Tensor, labels: torch.Tensor, rows: np.ndarray) -> None:
    """Swap Image 1 and Image 2 of ``rows`` in place and give them the inverse motion.

    A pair read backwards is another valid pair, labelled with the motion from pose 2 back to
    pose 1. It doubles what a data set shows the network.
    """
    if len(rows) == 0:
        return
    rows_t = torch.from_numpy(rows)
    images[rows_t] = images[rows_t].flip(1)
    back = invert_difference(labels[rows_t].double().numpy())
    labels[rows_t] = torch.from_numpy(back).to(labels.dtype)
