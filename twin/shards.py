"""The on-disk format of training data: a folder of NumPy shards that streams from disk.

A data set folder holds ``dataset.json`` (what was asked for: the resume check compares it) and
``shard_NNNNN/`` folders, each with plain ``.npy`` arrays of equal length N:

- ``images.npy``: (N, V, H, W, 3) uint8 wrist images; V = 2 (Image 1, Image 2) for CNN_approach
  data, 1 for CNN_avoid data.
- ``labels.npy``: (N, 6) float32 Δx of :mod:`twin.pose` [m, rad], or (N, 180) float32 G_n.
- ``poses.npy``: (N, V, 4, 4) float64 camera poses (MuJoCo camera axes, WAIST frame) [m].
- ``joints.npy``: (N, V, 6) float64 left-arm joint angles [rad] that reach those poses.
- ``pairs.npy``: (N,) int8 index into ``dataset.json``'s ``pairs`` (the ranges drawn from).
- ``scenes.npy``: (N,) int16 index into the shard's ``scenes.json``, the scenes drawn.

``.npy`` files open memory-mapped, so a trainer reads samples in any order without loading a
data set into memory. A shard is written into a hidden staging folder beside it and renamed
when complete: an interrupted run leaves no half shard, and a rerun regenerates only what is
missing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.files import staged_folder, write_json

from .errors import TwinError

ARRAYS = ("images", "labels", "poses", "joints", "pairs", "scenes")
MANIFEST = "dataset.json"


class DatasetError(TwinError):
    """A data set folder that is missing, incomplete or was made with other settings."""


def shard_dir(folder: Path, index: int) -> Path:
    """Where shard ``index`` lives."""
    return folder / f"shard_{index:05d}"


def write_shard(
    folder: Path, index: int, arrays: dict[str, np.ndarray], scenes: list[dict]
) -> None:
    """Write one shard atomically (a temporary folder renamed into place)."""
    lengths = {len(arrays[k]) for k in ARRAYS}
    if len(lengths) != 1:
        raise ValueError(f"shard {index}: arrays of different lengths {sorted(lengths)}")
    with staged_folder(shard_dir(folder, index), whole=True) as tmp:
        for key in ARRAYS:
            np.save(tmp / f"{key}.npy", arrays[key])
        (tmp / "scenes.json").write_text(json.dumps(scenes) + "\n")


def shard_length(folder: Path, index: int) -> int | None:
    """Samples in a complete shard, or None when it is absent or unreadable."""
    try:
        return len(np.load(shard_dir(folder, index) / "pairs.npy", mmap_mode="r"))
    except (OSError, ValueError):
        return None


def read_manifest(folder: Path) -> dict:
    """The ``dataset.json`` of a data set folder."""
    path = folder / MANIFEST
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path}: not found; is {folder} a data set folder?") from None
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: unreadable ({err})") from None


def write_manifest(folder: Path, manifest: dict) -> None:
    """Write ``dataset.json`` atomically."""
    write_json(folder / MANIFEST, manifest)


@dataclass(frozen=True)
class Shards:
    """Every shard of a data set, memory-mapped, addressed by one global sample index."""

    manifest: dict
    images: tuple[np.ndarray, ...]
    labels: tuple[np.ndarray, ...]
    pairs: tuple[np.ndarray, ...]
    offsets: np.ndarray  # (S + 1,) first global index of each shard, then the total

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def locate(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shard number and row within it of each global index."""
        shard = np.searchsorted(self.offsets, index, side="right") - 1
        return shard, index - self.offsets[shard]

    def images_at(self, index: np.ndarray) -> np.ndarray:
        """The images of the given global indices, in that order (read from the maps)."""
        shard, row = self.locate(np.asarray(index))
        return np.stack([self.images[s][r] for s, r in zip(shard, row, strict=True)])


def open_shards(folder: Path) -> Shards:
    """Memory-map every complete shard of a data set folder.

    Raises:
        DatasetError: no manifest, or no complete shard.
    """
    manifest = read_manifest(folder)
    count = int(manifest["shards"])
    present = [i for i in range(count) if shard_length(folder, i)]
    if not present:
        raise DatasetError(f"{folder}: no complete shard; run `twin dataset` to generate it")
    maps = {
        key: tuple(np.load(shard_dir(folder, i) / f"{key}.npy", mmap_mode="r") for i in present)
        for key in ("images", "labels", "pairs")
    }
    lengths = [len(p) for p in maps["pairs"]]
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return Shards(manifest, maps["images"], maps["labels"], maps["pairs"], offsets)
