"""Files and folders a reader never sees half-written: written beside their place, then renamed.

The one atomic-write helper of the project: perception is the package every other one but
``drivers`` may import (``drivers/recording.py`` keeps its own for the MCAP stream).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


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
        os.replace(tmp, path)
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
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = out.with_name(f".{out.name}.{os.getpid()}.staging")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    try:
        yield stage
        if not whole:
            out.mkdir(exist_ok=True)
            for f in stage.iterdir():
                os.replace(f, out / f.name)
        elif out.exists():
            old = out.with_name(f".{out.name}.{os.getpid()}.old")
            os.replace(out, old)
            os.replace(stage, out)
            shutil.rmtree(old)
        else:
            os.replace(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
