"""Loading trained networks: a ``<task>.json`` config beside its ``<task>.safetensors``.

The shipped ``cpu`` model lives in ``control/weights/cpu/`` (see its MODEL_CARD.md); the
learned policy loads it when no other model folder is given. A model folder holds
``approach``, ``avoid`` and, optionally, ``approach_fine`` (the CNN_approach fine-tuned near
the goal). :func:`export` writes one from training runs, CNN_avoid's weights in half
precision (the repository's 20 MB budget; a safety value needs no more); every network
computes in float32 after loading.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import torch
from pydantic import ValidationError
from safetensors.torch import load_file, save_file

from perception.files import staged_folder

from .networks import ApproachNet, AvoidNet, NetworkConfig, build_network

#: The model committed in the repository and loaded by default.
SHIPPED = Path(__file__).parent / "weights" / "cpu"


class CheckpointError(Exception):
    """A model file that is missing, unreadable or does not match its config."""


#: The networks of a model folder: file stem → task.
STEMS = {"approach": "approach", "approach_fine": "approach", "avoid": "avoid"}


def load_network(folder: Path, task: str, stem: str | None = None) -> ApproachNet | AvoidNet:
    """The network ``task`` (approach or avoid) saved in ``folder``, in eval mode.

    Args:
        folder: the model folder (or a ``control train`` output folder).
        task: approach or avoid.
        stem: the file name without extension, when it is not the task's.

    Raises:
        CheckpointError: the message names the file.
    """
    stem = stem or task
    meta_path, weights_path = folder / f"{stem}.json", folder / f"{stem}.safetensors"
    try:
        meta = json.loads(meta_path.read_text())
        config = NetworkConfig(**meta["network"])
    except FileNotFoundError:
        raise CheckpointError(f"{meta_path}: not found (train one with `control train`)") from None
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValidationError) as err:
        reason = str(err).splitlines()[0]
        raise CheckpointError(f"{meta_path}: not a network config ({reason})") from None
    if config.task != task:
        raise CheckpointError(f"{meta_path}: holds a {config.task} network, not {task}")
    net = build_network(config)
    try:
        state = {k: v.float() for k, v in load_file(str(weights_path)).items()}
        net.load_state_dict(state)
    except FileNotFoundError:
        raise CheckpointError(f"{weights_path}: not found") from None
    except Exception as err:  # safetensors raises its own errors; torch raises RuntimeError
        reason = str(err).splitlines()[0]
        raise CheckpointError(f"{weights_path}: does not fit {meta_path} ({reason})") from None
    # A NaN weight (a diverged run, a damaged file) would reach the loop as a NaN step, which
    # the QP can only refuse without saying why.
    if bad := [k for k, v in state.items() if not torch.isfinite(v).all()]:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise CheckpointError(f"{weights_path}: non-finite values in {bad[0]}{more}")
    net.eval()
    return net


def has_network(folder: Path, stem: str) -> bool:
    """Whether ``folder`` holds the network ``stem`` (an optional one: approach_fine)."""
    return (folder / f"{stem}.json").is_file()


def _export_network(stem: str, run: Path, folder: Path) -> None:
    if stem not in STEMS:
        raise CheckpointError(f"{stem}: not a network of a model folder ({', '.join(STEMS)})")
    net = load_network(run, STEMS[stem])
    half = STEMS[stem] == "avoid"
    tensors = {
        k: v.half() if half and v.is_floating_point() else v for k, v in net.state_dict().items()
    }
    save_file(tensors, str(folder / f"{stem}.safetensors"))
    meta = json.loads((run / f"{STEMS[stem]}.json").read_text())
    meta["stored"] = "float16" if half else "float32"
    (folder / f"{stem}.json").write_text(json.dumps(meta, indent=2) + "\n")
    if (run / "curve.png").is_file():
        shutil.copy2(run / "curve.png", folder / f"{stem}_curve.png")


def export(runs: dict[str, Path], out: Path) -> None:
    """Write a model folder from training runs: stem → run folder (``control train --out``).

    Each run's best network is copied (CNN_avoid's weights in float16), its training curve as
    ``<stem>_curve.png``; other files already in ``out`` (the model card) are kept. ``out`` is
    replaced as a whole (written beside it, then renamed), so a reader never sees half a
    model.

    Raises:
        CheckpointError: an unknown stem or an unreadable run, named.
    """
    with staged_folder(out, whole=True) as staging:
        for keep in out.glob("*") if out.is_dir() else []:
            if keep.suffix not in (".json", ".safetensors"):  # the model card
                shutil.copy2(keep, staging / keep.name)
        for stem, run in runs.items():
            _export_network(stem, run, staging)


def model_summary(folder: Path, task: str) -> dict:
    """The saved metadata of a network (config, data, best epoch)."""
    return json.loads((folder / f"{task}.json").read_text())


def to_batch(image: np.ndarray) -> torch.Tensor:
    """A (H, W, 3) uint8 NumPy image as a batch of one."""
    return torch.from_numpy(image).unsqueeze(0)
