"""Training CNN_approach and CNN_avoid on twin data, resumable, with the paper's losses.

Losses (§4.1-4.2): the squared error of Δx (each axis divided by its spread in the training
labels, so millimetres and degrees weigh alike) and the mean squared error of the 180 G_n.
The learning rate warms up for one epoch and then follows a cosine to zero; it is a function
of the step, so a resumed run continues exactly where it stopped. The samples come from
:mod:`control.samples`; what a run writes, and resumes from, is :mod:`control.training_files`.
"""

from __future__ import annotations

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
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from twin.shards import location

from .distributed import current, global_batchnorm, my_share
from .networks import ApproachNet, AvoidNet, build_network, network_config
from .samples import Split, reverse
from .training_files import read_checkpoint, restore, save_epoch


def has_bfloat16_units(device: str) -> bool:
    """Whether ``device`` computes in bfloat16 natively (autocast then pays off).

    A CPU needs AVX512-BF16 or AMX (torch's own checks): without them autocast emulates the
    type, and a bfloat16 step is many times slower than a float32 one (``bench/networks.py``
    measures both on the machine at hand).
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
        TrainingError: data of the other task, or a checkpoint made with another config.
        twin.shards.DatasetError: a data folder is missing, empty or of mixed image sizes.
    """
    torch.manual_seed(config.seed)
    ranks = current()
    folders = [location(d) for d in config.data]
    split = Split(folders, config.val_fraction, config.limit, config.seed)
    about = {
        "data": [
            {"folder": d, "set": m["set"], "size": m["size"], "seed": m["seed"]}
            for d, m in zip(config.data, (s.manifest for s in split.sets), strict=True)
        ],
        "samples": {"train": int(len(split.train)), "val": int(len(split.val))},
    }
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
    saved = {
        "train": config.model_dump(),
        "network": net_config.model_dump(),
        "state": {"epoch": 0, "history": [], "best": None, "seconds": 0.0},
    }
    previous = read_checkpoint(out) if resume else None
    if previous is not None:
        _check_resumable(config, previous["train"], out)
        restore(out, net, opt)
        saved |= {"network": previous["network"], "state": previous["state"]}
    state = saved["state"]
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
            save_epoch(out, config.task, net, opt, saved, record, about)
        if ranks.world > 1:
            dist.barrier()  # the checkpoint is on disk before any rank may stop
        on_epoch(record if ranks.writer else {"epoch": epoch + 1})
    return state["best"] if ranks.writer else None


def _check_resumable(config: TrainConfig, saved: dict, out: Path) -> None:
    """Refuse a checkpoint made with other settings; more epochs may be asked of any run."""
    fields = TrainConfig.model_fields
    diff = [
        k
        for k, v in config.model_dump().items()
        if saved.get(k, fields[k].default) != v and k != "epochs"
    ]
    if diff:
        raise TrainingError(
            f"{out / 'checkpoint.json'}: made with other settings ({', '.join(diff)}); "
            "use another --out, the same flags, or --restart"
        )
