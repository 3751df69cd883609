"""One ``control train`` job: its progress display and its errors, in one process or per rank.

``control train --nproc N`` starts N ranks on this host (:func:`control.distributed.spawn`);
under ``torchrun`` each process is one rank of the group torchrun describes. Either way each
rank runs :func:`run`: rank 0 shows the progress bar, writes the checkpoints and prints the
result; a bad input is one line on stderr and exit status 2 from whichever rank finds it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

from twin.errors import TwinError

from .checkpoint import CheckpointError
from .distributed import current
from .training import TrainConfig, TrainingError, train


def describe(v: dict) -> str:
    """A validation record in words: mm and degrees, or the MSE of G_n."""
    if "mse" in v:
        return f"val MSE {v['mse']:.4f}"
    return f"val {v['position_mm']:.2f} mm {v['orientation_deg']:.2f} deg"


def run(config: TrainConfig, dest: Path, resume: bool, device: str) -> None:
    """Train ``config`` into ``dest`` with rank 0's progress bar; exit 2 on bad input."""
    writer = current().writer
    columns = (
        *Progress.get_default_columns()[:1],
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=not writer) as bar:
        job = bar.add_task(f"{config.task}: starting", total=None)
        last = {"text": "no validation yet"}

        def on_step(step: int, total: int, loss: float) -> None:
            bar.update(job, completed=step, total=total)
            bar.update(job, description=f"{config.task} loss {loss:.4f}, {last['text']}")

        def on_epoch(record: dict) -> None:
            if "val" not in record:
                return
            last["text"] = f"epoch {record['epoch']} {describe(record['val'])}"
            bar.console.print(
                f"epoch {record['epoch']:3d}  loss {record['train_loss']:.4f}  "
                f"{describe(record['val'])}  ({record['seconds']:.0f} s)"
            )

        try:
            best = train(config, dest, resume, on_step, on_epoch, device)
        except (TrainingError, TwinError, CheckpointError) as err:
            if writer:  # every rank meets the same input
                print(f"error: {err}", file=sys.stderr)
            sys.exit(2)
    if writer and best is not None:
        weights = dest / f"{config.task}.safetensors"
        print(f"best epoch {best['epoch']}: {describe(best['val'])} -> {weights}")
