"""Files and folders a reader never sees half-written: written beside their place, then renamed.

The one atomic-write helper of the project: perception is the package every other one but
``drivers`` may import (``drivers/recording.py`` keeps its own for the MCAP stream, by the
import rule). A rename is durable only once the bytes it names are on the disk and the folder
holding it is too, so every rename here flushes both (a power cut otherwise can leave an empty
file under the final name).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def flush_folder(path: Path) -> None:
    """Put a file's bytes, or a folder's entries (a rename in it), on the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def flush(path: Path) -> None:
    """Put a file's bytes, or a folder's entries and every file below it, on the disk."""
    if path.is_dir():
        for child in path.iterdir():
            if child.is_file() or child.is_dir():
                flush(child)
    flush_folder(path)


def durable_replace(src: Path, dst: Path) -> None:
    """Rename ``src`` (a file or a folder) to ``dst`` once its bytes are on the disk, durably."""
    flush(src)
    os.replace(src, dst)
    flush_folder(dst.parent)


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path`` (same suffix) that becomes ``path`` if the block succeeds.

    Any writer can fill it (PIL, matplotlib, an SDK); on an exception it is removed and ``path``
    is left as it was.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    tmp.unlink(missing_ok=True)
    try:
        yield tmp
        durable_replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with replacing(path) as tmp:
        tmp.write_text(text)


def write_json(path: Path, data: object) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically (paths and dates as strings)."""
    write_text(path, json.dumps(data, indent=2, default=str) + "\n")


@contextmanager
def staged_folder(out: Path, whole: bool = False) -> Iterator[Path]:
    """A staging folder beside ``out`` whose contents reach ``out`` only if the block succeeds.

    Args:
        out: the folder to fill.
        whole: replace ``out`` as a whole (a reader sees the old folder or the new one);
            otherwise each staged file replaces its namesake and other files in ``out`` stay
            (a run folder's recording is renamed in by its own session).

    A whole replacement takes two renames (the old folder aside, the new one in); a process
    killed between them leaves the old folder aside, and the next staging of ``out`` puts it
    back first (:func:`recover`), so no crash loses the folder.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    recover(out)
    stage = out.with_name(f".{out.name}.{os.getpid()}.staging")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    try:
        yield stage
        if not whole:
            out.mkdir(exist_ok=True)
            for f in stage.iterdir():
                durable_replace(f, out / f.name)
        elif out.exists():
            old = _aside(out)
            flush(stage)
            os.replace(out, old)
            os.replace(stage, out)
            flush_folder(out.parent)
            shutil.rmtree(old)
        else:
            durable_replace(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _aside(out: Path) -> Path:
    """Where a whole replacement puts the old ``out`` between its two renames."""
    return out.with_name(f".{out.name}.{os.getpid()}.old")


def recover(out: Path) -> None:
    """Put back a folder a killed whole replacement left aside; drop older leftovers.

    With ``out`` missing, the newest aside copy becomes ``out`` again; with ``out`` there,
    asides are the old folders of replacements that finished but for their clean-up.
    """
    asides = sorted(out.parent.glob(f".{out.name}.*.old"), key=lambda p: p.stat().st_mtime)
    if asides and not out.exists():
        os.replace(asides.pop(), out)
        flush_folder(out.parent)
    for old in asides:
        shutil.rmtree(old, ignore_errors=True)
