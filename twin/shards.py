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

A data set may also live at an fsspec URL (``s3://bucket/sets/fine``, ``gs://...``, any
protocol whose fsspec package is installed), which every worker of a cluster can write. An
object store has no folder rename, but each object appears whole when its upload ends, so a
shard's ``pairs.npy`` is uploaded last and marks it complete (and is deleted first when a
shard is rewritten). Training memory-maps local files: a URL's complete shards are copied
once into a local cache (:func:`local_copy`) and read from there.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from perception.files import staged_folder, write_json

from .errors import TwinError

if TYPE_CHECKING:
    from fsspec import AbstractFileSystem

ARRAYS = ("images", "labels", "poses", "joints", "pairs", "scenes")
MANIFEST = "dataset.json"
#: Written last: a shard whose ``pairs.npy`` is there is complete (see the module's docstring).
MARK = "pairs"
#: A data set's place: a local folder, or an fsspec URL (a ``str`` with ``://``).
Folder = Path | str
#: The manifest's fields that make a shard's bytes what they are (``size`` may grow on resume).
IDENTITY = ("version", "set", "seed", "width", "height", "shard_size")


class DatasetError(TwinError):
    """A data set folder that is missing, incomplete or was made with other settings."""


def location(text: str) -> Folder:
    """``--out``/``--data`` as given: a URL stays a URL, anything else is a local folder.

    Raises:
        DatasetError: a URL whose protocol fsspec does not know, or whose package is missing.
    """
    if "://" not in text:
        return Path(text)
    import fsspec

    protocol = text.split("://", 1)[0]
    if protocol == "file":
        return Path(text.removeprefix("file://"))
    try:
        fsspec.get_filesystem_class(protocol)
    except (ValueError, ImportError) as err:
        raise DatasetError(f"{text}: {err}".splitlines()[0]) from None
    return text.rstrip("/")


def _remote(folder: Folder) -> AbstractFileSystem | None:
    """The file system of a URL, or None for a local folder."""
    if isinstance(folder, Path):
        return None
    import fsspec

    return fsspec.core.url_to_fs(folder)[0]


@contextmanager
def _store(url: str) -> Iterator[None]:
    """A store's refusal (credentials, a missing bucket, the network) as a DatasetError."""
    try:
        yield
    except OSError as err:
        raise DatasetError(f"{url}: {err}") from None


def shard_dir(folder: Folder, index: int) -> Folder:
    """Where shard ``index`` lives."""
    name = f"shard_{index:05d}"
    return folder / name if isinstance(folder, Path) else f"{folder}/{name}"


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def write_shard(
    folder: Folder, index: int, arrays: dict[str, np.ndarray], scenes: list[dict]
) -> None:
    """Write one shard atomically: a staging folder renamed into place, or ``pairs.npy`` last."""
    lengths = {len(arrays[k]) for k in ARRAYS}
    if len(lengths) != 1:
        raise ValueError(f"shard {index}: arrays of different lengths {sorted(lengths)}")
    fs = _remote(folder)
    if fs is None:
        with staged_folder(shard_dir(folder, index), whole=True) as tmp:
            for key in ARRAYS:
                np.save(tmp / f"{key}.npy", arrays[key])
            (tmp / "scenes.json").write_text(json.dumps(scenes) + "\n")
        return
    url = shard_dir(folder, index)
    with _store(url):
        if fs.exists(f"{url}/{MARK}.npy"):
            fs.rm_file(f"{url}/{MARK}.npy")  # incomplete again until the new one is uploaded
        for key in ARRAYS:
            if key != MARK:
                fs.pipe_file(f"{url}/{key}.npy", _npy(arrays[key]))
        fs.pipe_file(f"{url}/scenes.json", (json.dumps(scenes) + "\n").encode())
        fs.pipe_file(f"{url}/{MARK}.npy", _npy(arrays[MARK]))


def shard_length(folder: Folder, index: int) -> int | None:
    """Samples in a complete shard, or None when it is absent or unreadable."""
    fs = _remote(folder)
    try:
        if fs is None:
            return len(np.load(shard_dir(folder, index) / f"{MARK}.npy", mmap_mode="r"))
        return len(np.load(io.BytesIO(fs.cat_file(f"{shard_dir(folder, index)}/{MARK}.npy"))))
    except (OSError, ValueError):
        return None


def read_manifest(folder: Folder) -> dict:
    """The ``dataset.json`` of a data set folder."""
    fs = _remote(folder)
    path = folder / MANIFEST if fs is None else f"{folder}/{MANIFEST}"
    try:
        return json.loads(path.read_text() if fs is None else fs.cat_file(path))
    except FileNotFoundError:
        raise DatasetError(f"{path}: not found; is {folder} a data set folder?") from None
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: unreadable ({err})") from None


def has_manifest(folder: Folder) -> bool:
    """Whether a data set was started at ``folder``."""
    fs = _remote(folder)
    if fs is None:
        return (folder / MANIFEST).exists()
    with _store(folder):
        return fs.exists(f"{folder}/{MANIFEST}")


def write_manifest(folder: Folder, manifest: dict) -> None:
    """Write ``dataset.json`` atomically (one upload is atomic on an object store)."""
    fs = _remote(folder)
    if fs is None:
        write_json(folder / MANIFEST, manifest)
        return
    with _store(folder):
        fs.pipe_file(f"{folder}/{MANIFEST}", (json.dumps(manifest, indent=2) + "\n").encode())


def cache_root() -> Path:
    """Where copies of remote data sets are kept: ``$TWINSERVO_CACHE`` or ``~/.cache/twinservo``."""
    return Path(os.environ.get("TWINSERVO_CACHE", Path.home() / ".cache" / "twinservo"))


def local_copy(url: str) -> Path:
    """A local folder holding a URL's manifest and every complete shard, copied once.

    A complete shard's bytes follow from the seed, so a shard already in the cache is not
    fetched again unless its length changed (a data set resumed with a larger ``--size``
    regrows its last shard); each is fetched into a staging folder and renamed. The ranks of
    one host take turns (a lock file), so each shard is fetched once per host.

    Raises:
        DatasetError: the URL holds another data set than the cached one (set, seed, images).
    """
    fs = _remote(url)
    manifest = read_manifest(url)
    name = url.rstrip("/").rsplit("/", 1)[-1]
    local = cache_root() / "data" / f"{name}-{hashlib.sha1(url.encode()).hexdigest()[:12]}"
    local.mkdir(parents=True, exist_ok=True)
    with open(local / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        cached = read_manifest(local) if has_manifest(local) else manifest
        changed = [k for k in IDENTITY if cached.get(k) != manifest.get(k)]
        if changed:
            raise DatasetError(
                f"{url}: its dataset.json's {changed[0]} differs from the cached copy's "
                f"({local}); remove that folder to fetch the new data set"
            )
        write_manifest(local, manifest)
        for i in range(int(manifest["shards"])):
            remote = shard_length(url, i)
            if remote is not None and shard_length(local, i) != remote:
                with staged_folder(shard_dir(local, i), whole=True) as tmp, _store(url):
                    for file in (*(f"{key}.npy" for key in ARRAYS), "scenes.json"):
                        fs.get_file(f"{shard_dir(url, i)}/{file}", str(tmp / file))
    return local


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


def open_shards(folder: Folder) -> Shards:
    """Memory-map every complete shard of a data set folder (a URL's from its local copy).

    Raises:
        DatasetError: no manifest, or no complete shard.
    """
    if not isinstance(folder, Path):
        folder = local_copy(folder)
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
