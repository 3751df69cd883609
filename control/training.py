"""Training CNN_approach and CNN_avoid on twin data, resumable, with the paper's losses.

Losses (§4.1-4.2): the squared error of Δx (each axis divided by its spread in the training
labels, so millimetres and degrees weigh alike) and the mean squared error of the 180 G_n.
Whole shards are held out for validation, so validation scenes are never trained on. The
learning rate warms up for one epoch and then follows a cosine to zero; it is a function of
the step, so a resumed run continues exactly where it stopped.

An output folder holds:

- ``checkpoint.safetensors`` and ``checkpoint.json``: weights, optimiser moments and the
  progress after the last finished epoch (what ``--resume`` reads);
- ``<task>.safetensors`` and ``<task>.json``: the best weights by validation error and their
  config, data and metrics (what :func:`control.checkpoint.load_network` reads);
- ``curve.png``: training loss and validation error per epoch.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import torch.distributed as dist
from pydantic import BaseModel, ConfigDict, Field, model_validator
from safetensors.torch import load_file, save_file
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from perception.files import replacing, write_json
from twin.pose import invert_difference
from twin.shards import Folder, Shards, location, open_shards

from .distributed import current, global_batchnorm, my_share
from .networks import ApproachNet, AvoidNet, NetworkConfig, build_network, network_config


def has_bfloat16_units(device: str) -> bool:
    """Whether ``device`` computes in bfloat16 natively (autocast then pays off).

    A CPU needs AVX512-BF16 or AMX (torch's own checks): without them autocast emulates the
    type, and a CNN_approach step took 58 ms per pair in bfloat16 against 5.0 ms in float32
    on an AVX2 AMD EPYC (1.7-1.8 against 3.4-3.5 ms on a Xeon with AMX).
    """
    if device.startswith("cuda"):
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def resolved_precision(precision: str, device: str) -> str:
    """``auto`` as bfloat16 where ``device`` has bfloat16 units, else float32; others as given."""
    if precision != "auto":
        return precision
    return "bfloat16" if has_bfloat16_units(device) else "float32"


class TrainingError(Exception):
    """Training cannot start or resume (bad data, a checkpoint of other settings)."""


class TrainConfig(BaseModel):
    """What a training run was asked to do (saved in every checkpoint)."""

    model_config = ConfigDict(extra="forbid")

    task: Literal["approach", "avoid"]
    data: list[str] = Field(description="data set folders or fsspec URLs")
    preset: Literal["cpu", "paper"] = "cpu"
    epochs: int = Field(20, gt=0)
    batch_size: int = Field(64, gt=0)
    lr: float = Field(1e-3, gt=0, description="peak learning rate")
    weight_decay: float = Field(1e-4, ge=0)
    val_fraction: float = Field(0.1, ge=0, lt=1, description="share of shards held out")
    limit: int | None = Field(None, gt=0, description="use at most this many training samples")
    seed: int = 0
    init: str | None = Field(None, description="model folder whose weights the run starts from")
    swap: bool = Field(
        False, description="approach: train on half the pairs reversed, with the inverse Δx"
    )
    precision: Literal["float32", "bfloat16"] = Field(
        "float32",
        description="arithmetic of the training steps; weights and validation stay float32",
    )

    @model_validator(mode="after")
    def _swap_needs_pairs(self) -> TrainConfig:
        if self.swap and self.task != "approach":
            raise ValueError("--swap reverses image pairs: approach only")
        return self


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
            raise TrainingError(f"data sets of different image sizes or views: {sorted(sizes)}")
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
            raise TrainingError(f"no training samples in {', '.join(map(str, folders))}")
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


def _forward(net: ApproachNet | AvoidNet, images: torch.Tensor) -> torch.Tensor:
    """Network output in label units: normalised Δx, or G_n in [0, 1]."""
    if isinstance(net, ApproachNet):
        return net(images[:, 0], images[:, 1])
    return net.predict(images[:, 0])


class _Losses(nn.Module):
    """The per-sample training loss as a module's forward: what DDP synchronises."""

    def __init__(self, net: ApproachNet | AvoidNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """(B,) losses: the scaled squared Δx error summed, or the mean squared G_n error."""
        out = _forward(self.net, images)
        if isinstance(self.net, ApproachNet):
            return ((out - labels / self.net.scale) ** 2).sum(1)
        return ((out - labels) ** 2).mean(1)


@torch.inference_mode()
def evaluate(net: ApproachNet | AvoidNet, split: Split, index: np.ndarray, batch: int) -> dict:
    """Validation metrics: mean |error| per axis [mm, deg] for approach, MSE for avoid."""
    net.eval()
    device = next(net.parameters()).device
    errors = []
    for start in range(0, len(index), batch):
        images, labels = split.batch(index[start : start + batch])
        images = images.to(device)
        if isinstance(net, ApproachNet):
            out = net.predict(images[:, 0], images[:, 1])
        else:
            out = net.predict(images[:, 0])
        errors.append((out.cpu() - labels).numpy())
    err = (
        np.concatenate(errors)
        if errors
        else np.zeros((0, 6 if isinstance(net, ApproachNet) else 180))
    )
    if isinstance(net, ApproachNet):
        mae = np.abs(err).mean(0) if len(err) else np.full(6, np.nan)
        return {
            "mae_mm": (mae[:3] * 1000).round(3).tolist(),
            "mae_deg": np.degrees(mae[3:]).round(3).tolist(),
            "position_mm": float(np.linalg.norm(err[:, :3], axis=1).mean() * 1000)
            if len(err)
            else math.nan,
            "orientation_deg": float(np.degrees(np.linalg.norm(err[:, 3:], axis=1)).mean())
            if len(err)
            else math.nan,
        }
    return {"mse": float((err**2).mean()) if len(err) else math.nan}


def _score(metrics: dict) -> float:
    """One number to pick the best epoch by (lower is better)."""
    if "mse" in metrics:
        return metrics["mse"]
    return metrics["position_mm"] + metrics["orientation_deg"]  # 1 mm weighs as 1 degree


def schedule(
    opt: torch.optim.Optimizer, steps_per_epoch: int, total: int, start: int = 0
) -> torch.optim.lr_scheduler.LRScheduler:
    """Linear warm-up over the first epoch, then a cosine to zero at ``total`` steps.

    Built anew on resume and stepped to ``start``, so a run given more epochs stretches its
    cosine from where it stands (the scheduler's saved state would keep the old length).
    """
    from torch.optim.lr_scheduler import CosineAnnealingLR, LinearLR, SequentialLR

    warm = max(1, steps_per_epoch)
    up = LinearLR(opt, start_factor=1 / warm, end_factor=1.0, total_iters=max(1, warm - 1))
    down = CosineAnnealingLR(opt, T_max=max(1, total - warm))
    sched = SequentialLR(opt, [up, down], milestones=[warm])
    with warnings.catch_warnings():  # stepping before any optimiser step is the point here
        warnings.simplefilter("ignore", UserWarning)
        for _ in range(start):
            sched.step()
    return sched


def _warm_start(net: ApproachNet | AvoidNet, folder: Path, task: str) -> None:
    """Start from the weights of ``folder``'s network (fine-tuning on other data).

    CNN_approach's outputs are in units of its label scale, which the new data sets anew: the
    last layer is rescaled so that the network starts out predicting the same Δx in metres.
    """
    from .checkpoint import load_network

    old = load_network(folder, task)
    if old.config.model_dump(exclude={"label_scale"}) != net.config.model_dump(
        exclude={"label_scale"}
    ):
        raise TrainingError(f"{folder}: its {task} network has another architecture or input size")
    scale = net.scale.clone() if isinstance(net, ApproachNet) else None
    net.load_state_dict(old.state_dict())
    if scale is not None:
        last = net.head.fc[-1]
        with torch.no_grad():
            ratio = old.scale / scale
            last.weight.mul_(ratio[:, None])
            last.bias.mul_(ratio)
            net.scale.copy_(scale)


def _optimiser_tensors(opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """The optimiser's ``state_dict()`` state as flat safetensors keys ``optim.<i>.<name>``."""
    return {
        f"optim.{i}.{key}": torch.as_tensor(value).clone()
        for i, per_param in opt.state_dict()["state"].items()
        for key, value in per_param.items()
    }


def _load_optimiser(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor]) -> None:
    """Give ``opt`` the state :func:`_optimiser_tensors` saved, through ``load_state_dict``."""
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, i, name = key.split(".", 2)
            state.setdefault(int(i), {})[name] = value
    opt.load_state_dict({"state": state, "param_groups": opt.state_dict()["param_groups"]})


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


def train(
    config: TrainConfig,
    out: Path,
    resume: bool = True,
    on_step: Callable[[int, int, float], None] = lambda step, total, loss: None,
    on_epoch: Callable[[dict], None] = lambda record: None,
    device: str = "cpu",
) -> dict | None:
    """Train (or resume) one network into ``out``; returns the best epoch's record.

    In a process group (:mod:`control.distributed`) every rank calls it: each trains on its
    share of every global batch; rank 0 validates, writes and reports ``on_step``; every rank
    calls ``on_epoch`` once the epoch's checkpoint is on disk (the others with the epoch
    number only) and the others return None.

    Raises:
        TrainingError: unusable data, or a checkpoint made with another config.
        twin.shards.DatasetError: a data folder is missing or empty.
    """
    torch.manual_seed(config.seed)
    ranks = current()
    folders = [location(d) for d in config.data]
    split = Split(folders, config.val_fraction, config.limit, config.seed)
    manifests = [s.manifest for s in split.sets]
    views = 1 if config.task == "avoid" else 2
    if split.views != views:
        raise TrainingError(
            f"{config.task} needs data with {views} image(s) per sample, got {split.views}"
        )
    scale = None
    if config.task == "approach":
        scale = np.maximum(split.labels[split.train].std(0), 1e-6).astype(float).round(6).tolist()
    net_config = network_config(
        config.task, config.preset, width=split.width, height=split.height, label_scale=scale
    )
    net = build_network(net_config)
    if config.init is not None:
        _warm_start(net, Path(config.init), config.task)
    net.to(device)  # before the optimiser: a resumed state is loaded onto the parameters' device
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_json, ckpt_weights = out / "checkpoint.json", out / "checkpoint.safetensors"
    state = {"epoch": 0, "history": [], "best": None, "seconds": 0.0}
    if resume and ckpt_json.exists():
        saved = json.loads(ckpt_json.read_text())
        # More epochs may be asked of a finished run; the cosine then stretches from here.
        fields = TrainConfig.model_fields
        diff = [
            k
            for k, v in config.model_dump().items()
            if saved["train"].get(k, fields[k].default) != v and k != "epochs"
        ]
        if diff:
            raise TrainingError(
                f"{ckpt_json}: made with other settings ({', '.join(diff)}); "
                "use another --out, the same flags, or --restart"
            )
        tensors = load_file(str(ckpt_weights))
        net.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        _load_optimiser(opt, tensors)
        state = saved["state"]
        net_config = NetworkConfig(**saved["network"])
    losses_of: nn.Module = _Losses(net)
    if ranks.world > 1:
        losses_of = DistributedDataParallel(global_batchnorm(losses_of))
    steps_per_epoch = math.ceil(len(split.train) / config.batch_size)
    total = steps_per_epoch * config.epochs
    sched = schedule(opt, steps_per_epoch, total, state["epoch"] * steps_per_epoch)
    for epoch in range(state["epoch"], config.epochs):
        started = time.perf_counter()
        net.train()
        rng = np.random.default_rng([config.seed, epoch])
        order = rng.permutation(split.train)
        flip = rng.random(len(split.labels)) < 0.5 if config.swap else None
        losses = []
        for k in range(steps_per_epoch):
            step = epoch * steps_per_epoch + k
            index = np.sort(order[k * config.batch_size : (k + 1) * config.batch_size])
            mine = my_share(index, ranks)
            images, labels = split.batch(mine)
            if flip is not None:
                reverse(images, labels, np.flatnonzero(flip[mine]))
            with torch.autocast(device, torch.bfloat16, enabled=config.precision == "bfloat16"):
                each = losses_of(images.to(device), labels.to(device))
            # the sum over this rank's share, so DDP's mean over ranks is the batch's mean
            loss = each.sum() * (ranks.world / len(index))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            batch_sum = each.detach().sum()
            if ranks.world > 1:
                dist.all_reduce(batch_sum)
            losses.append(batch_sum.item() / len(index))
            if ranks.writer:
                on_step(step + 1, total, float(np.mean(losses[-20:])))
        if ranks.writer:
            metrics = evaluate(
                net, split, split.val if len(split.val) else split.train, config.batch_size
            )
            state["seconds"] += time.perf_counter() - started
            record = {
                "epoch": epoch + 1,
                "train_loss": float(np.mean(losses)),
                "val": metrics,
                "seconds": round(state["seconds"], 1),
            }
            state["history"].append(record)
            state["epoch"] = epoch + 1
            _save_epoch(out, config, net, net_config, opt, state, record, manifests, split)
        if ranks.world > 1:
            dist.barrier()  # the checkpoint is on disk before any rank may stop
        on_epoch(record if ranks.writer else {"epoch": epoch + 1})
    return state["best"] if ranks.writer else None


def _save_epoch(
    out: Path,
    config: TrainConfig,
    net: ApproachNet | AvoidNet,
    net_config: NetworkConfig,
    opt: torch.optim.Optimizer,
    state: dict,
    record: dict,
    manifests: list[dict],
    split: Split,
) -> None:
    """Write the epoch's checkpoint, its curve and, when it is the best so far, the network."""
    weights = {f"model.{k}": v for k, v in net.state_dict().items()}
    if state["best"] is None or _score(record["val"]) <= _score(state["best"]["val"]):
        state["best"] = record
        _save_weights(out / f"{config.task}.safetensors", dict(net.state_dict()))
        write_json(
            out / f"{config.task}.json",
            {
                "network": net_config.model_dump(),
                "train": config.model_dump(),
                "data": [
                    {"folder": d, "set": m["set"], "size": m["size"], "seed": m["seed"]}
                    for d, m in zip(config.data, manifests, strict=True)
                ],
                "samples": {"train": int(len(split.train)), "val": int(len(split.val))},
                "best": record,
            },
        )
    _save_weights(out / "checkpoint.safetensors", weights | _optimiser_tensors(opt))
    write_json(
        out / "checkpoint.json",
        {"train": config.model_dump(), "network": net_config.model_dump(), "state": state},
    )
    plot_curve(state["history"], out / "curve.png")
