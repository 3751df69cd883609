"""Loading trained networks: a ``<task>.json`` config beside its ``<task>.safetensors``.

The shipped ``cpu`` model lives in ``control/weights/cpu/`` (see its MODEL_CARD.md); the
learned policy loads it when no other model folder is given.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from pydantic import ValidationError
from safetensors.torch import load_file

from .networks import ApproachNet, AvoidNet, NetworkConfig, build_network

#: The model committed in the repository and loaded by default.
SHIPPED = Path(__file__).parent / "weights" / "cpu"


class CheckpointError(Exception):
    """A model file that is missing, unreadable or does not match its config."""


def load_network(folder: Path, task: str) -> ApproachNet | AvoidNet:
    """The network ``task`` (approach or avoid) saved in ``folder``, in eval mode.

    Raises:
        CheckpointError: the message names the file.
    """
    meta_path, weights_path = folder / f"{task}.json", folder / f"{task}.safetensors"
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
        net.load_state_dict(load_file(str(weights_path)))
    except FileNotFoundError:
        raise CheckpointError(f"{weights_path}: not found") from None
    except Exception as err:  # safetensors raises its own errors; torch raises RuntimeError
        reason = str(err).splitlines()[0]
        raise CheckpointError(f"{weights_path}: does not fit {meta_path} ({reason})") from None
    net.eval()
    return net


def model_summary(folder: Path, task: str) -> dict:
    """The saved metadata of a network (config, data, best epoch)."""
    return json.loads((folder / f"{task}.json").read_text())


def to_batch(image: np.ndarray) -> torch.Tensor:
    """A (H, W, 3) uint8 NumPy image as a batch of one."""
    return torch.from_numpy(image).unsqueeze(0)
