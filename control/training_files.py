"""What a training run writes into its folder, and what ``--resume`` reads back.

- ``checkpoint.safetensors`` and ``checkpoint.json``: weights, optimiser moments and the
  progress after the last finished epoch;
- ``<task>.safetensors`` and ``<task>.json``: the best weights by validation error and their
  config, data and metrics (what :func:`control.checkpoint.load_network` reads);
- ``curve.png``: training loss and validation error per epoch.

Every file is written beside its place and renamed in, so a run stopped at any moment leaves
the previous epoch's files whole.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from perception.files import replacing, write_json

CHECKPOINT_JSON = "checkpoint.json"
CHECKPOINT_WEIGHTS = "checkpoint.safetensors"


def score(metrics: dict) -> float:
    """One number to pick the best epoch by (lower is better)."""
    if "mse" in metrics:
        return metrics["mse"]
    return metrics["position_mm"] + metrics["orientation_deg"]  # 1 mm weighs as 1 degree


def read_checkpoint(out: Path) -> dict | None:
    """The saved ``checkpoint.json`` of ``out``, or None when it has none."""
    path = out / CHECKPOINT_JSON
    return json.loads(path.read_text()) if path.exists() else None


def restore(out: Path, net: nn.Module, opt: torch.optim.Optimizer) -> None:
    """Give ``net`` and ``opt`` the weights and moments of ``out``'s checkpoint."""
    tensors = load_file(str(out / CHECKPOINT_WEIGHTS))
    net.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, i, name = key.split(".", 2)
            state.setdefault(int(i), {})[name] = value
    opt.load_state_dict({"state": state, "param_groups": opt.state_dict()["param_groups"]})


def _optimiser_tensors(opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """The optimiser's ``state_dict()`` state as flat safetensors keys ``optim.<i>.<name>``."""
    return {
        f"optim.{i}.{key}": torch.as_tensor(value).clone()
        for i, per_param in opt.state_dict()["state"].items()
        for key, value in per_param.items()
    }


def _save_weights(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    with replacing(path) as tmp:
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))


def plot_curve(history: list[dict], path: Path) -> None:
    """Training loss and validation error per epoch, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    a.semilogy(epochs, [h["train_loss"] for h in history], "o-")
    a.set(xlabel="epoch", ylabel="training loss", title="loss")
    if "position_mm" in history[0]["val"]:
        b.plot(epochs, [h["val"]["position_mm"] for h in history], "o-", label="position [mm]")
        b.plot(
            epochs, [h["val"]["orientation_deg"] for h in history], "s-", label="orientation [deg]"
        )
        b.set(ylabel="mean validation error")
        b.legend()
    else:
        b.plot(epochs, [h["val"]["mse"] for h in history], "o-")
        b.set(ylabel="validation MSE of G_n")
    b.set(xlabel="epoch", title="validation")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def save_epoch(
    out: Path,
    task: str,
    net: nn.Module,
    opt: torch.optim.Optimizer,
    saved: dict,
    record: dict,
    about: dict,
) -> None:
    """Write the epoch's checkpoint, its curve and, when it is the best so far, the network.

    ``saved`` is what ``checkpoint.json`` holds: the run's ``train`` config, its ``network``
    config and its ``state`` (epoch, history, best); ``about`` goes into ``<task>.json`` beside
    them (the data sets and sample counts).
    """
    state = saved["state"]
    if state["best"] is None or score(record["val"]) <= score(state["best"]["val"]):
        state["best"] = record
        _save_weights(out / f"{task}.safetensors", dict(net.state_dict()))
        info = {"network": saved["network"], "train": saved["train"], **about, "best": record}
        write_json(out / f"{task}.json", info)
    weights = {f"model.{k}": v for k, v in net.state_dict().items()}
    _save_weights(out / CHECKPOINT_WEIGHTS, weights | _optimiser_tensors(opt))
    write_json(out / CHECKPOINT_JSON, saved)
    plot_curve(state["history"], out / "curve.png")
