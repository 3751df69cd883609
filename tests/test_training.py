"""Networks and training: shapes, overfitting a small set, checkpoints that reload and resume."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from control import networks
from control.checkpoint import CheckpointError, load_network
from control.networks import build_network, correlation, network_config
from control.training import TrainConfig, TrainingError, evaluate, schedule, train
from twin.dataset import generate, plan
from twin.shards import DatasetError


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    """64 pairs of set B and 64 avoid samples."""
    root = tmp_path_factory.mktemp("train_data")
    out = {"B": root / "B", "avoid": root / "avoid"}
    generate(plan(out["B"], "B", 64, 0, 128, 96, 32), workers=1)
    generate(plan(out["avoid"], "avoid", 64, 0, 128, 96, 32), workers=1)
    return out


def test_correlation_finds_a_shift():
    """Correlating a map with itself shifted by (1, 2) peaks at that displacement."""
    torch.manual_seed(0)
    f1 = torch.randn(1, 8, 12, 16)
    f2 = torch.roll(f1, shifts=(1, 2), dims=(2, 3))
    corr = correlation(f1, f2, 3)[0, :, 4:-4, 4:-4].mean((1, 2))
    i, j = divmod(int(corr.argmax()), 7)
    assert (i - 3, j - 3) == (1, 2)


@pytest.mark.parametrize("form", ["_all_pairs", "_row_bands"])
@pytest.mark.parametrize("shape", [(2, 5, 6, 7), (2, 5, 20, 9)])
def test_correlation_is_the_mean_of_shifted_products(form: str, shape: tuple) -> None:
    """Every channel, edges included, equals its definition: mean_c f1 · (f2 shifted, 0 outside)."""
    torch.manual_seed(1)
    (f1, f2), d, h, w = (torch.randn(shape) for _ in range(2)), 2, shape[2], shape[3]
    padded = torch.nn.functional.pad(f2, (d, d, d, d))
    expected = torch.stack(
        [
            (f1 * padded[:, :, i : i + h, j : j + w]).mean(1)
            for i in range(2 * d + 1)
            for j in range(2 * d + 1)
        ],
        1,
    )
    correlate = getattr(networks, form)
    torch.testing.assert_close(correlate(f1, f2, d), expected, atol=1e-6, rtol=0)
    small = [torch.randn(1, 2, 3, 4, dtype=torch.float64, requires_grad=True) for _ in range(2)]
    assert torch.autograd.gradcheck(lambda a, b: correlate(a, b, 1), small)


def test_correlation_multiplies_the_fewest_pairs(monkeypatch) -> None:
    """All pairs on the cpu preset's 12 x 16 map (d = 4), row bands on the paper's 60 x 80."""
    used = []
    for form in ("_all_pairs", "_row_bands"):
        monkeypatch.setattr(networks, form, lambda *a, form=form: used.append(form))
    for h, w, d in [(12, 16, 4), (60, 80, 10)]:
        correlation(torch.zeros(1, 1, h, w), torch.zeros(1, 1, h, w), d)
    assert used == ["_all_pairs", "_row_bands"]


def test_cpu_preset_fits_the_shipping_budget():
    """Both cpu-preset networks together have under 5 M parameters (≤ 20 MB as float32)."""
    from control.networks import build_network

    total = sum(
        p.numel()
        for task in ("approach", "avoid")
        for p in build_network(network_config(task)).parameters()
    )
    assert total * 4 <= 20e6


def test_learning_rate_warms_up_then_decays():
    """The schedule rises over the first epoch, peaks, then falls to zero at the end."""
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1e-3)
    sched, lrs = schedule(opt, 10, 100), []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert lrs[5] == pytest.approx(6e-4)  # linear: (step + 1) / 10 of the peak
    assert lrs[55] == pytest.approx(0.5e-3 * (1 + math.cos(math.pi * 45 / 90)))
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:], strict=False))
    assert lrs[-1] < 1e-6
    resumed = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1e-3)
    schedule(resumed, 10, 100, start=55)
    assert resumed.param_groups[0]["lr"] == pytest.approx(lrs[55], rel=1e-9)


@pytest.mark.slow  # 45 s of training: `make test-all`
@pytest.mark.parametrize("task", ["approach", "avoid"])
def test_overfits_64_samples(data, tmp_path, task):
    """Training on 64 samples drives the loss down at least tenfold."""
    folder = data["B"] if task == "approach" else data["avoid"]
    config = TrainConfig(
        task=task, data=[str(folder)], epochs=25, batch_size=16, lr=2e-3, val_fraction=0
    )
    history = []
    train(config, tmp_path / task, on_epoch=history.append)
    assert history[-1]["train_loss"] <= history[0]["train_loss"] / 10


def test_checkpoint_reloads_with_identical_outputs(data, tmp_path):
    """The saved best network, reloaded, gives the same outputs as evaluation recorded."""
    config = TrainConfig(task="approach", data=[str(data["B"])], epochs=2, batch_size=16)
    best = train(config, tmp_path)
    net = load_network(tmp_path, "approach")
    from control.samples import Split

    split = Split([data["B"]], 0.1, None, 0)
    again = evaluate(net, split, split.val, 16)
    assert again == best["val"]
    images, _ = split.batch(split.val[:4])
    net2 = load_network(tmp_path, "approach")
    with torch.inference_mode():
        a = net.predict(images[:, 0], images[:, 1])
        b = net2.predict(images[:, 0], images[:, 1])
    assert torch.equal(a, b)
    meta = json.loads((tmp_path / "approach.json").read_text())
    assert meta["samples"] == {"train": 32, "val": 32}
    assert (tmp_path / "curve.png").stat().st_size > 1000


def test_warm_start_keeps_the_predictions_in_metres(data, tmp_path):
    """Fine-tuning starts from a model's weights: new label units, the same Δx in metres."""
    from control.training import _warm_start

    train(TrainConfig(task="approach", data=[str(data["B"])], epochs=1, batch_size=16), tmp_path)
    old = load_network(tmp_path, "approach")
    scale = [0.5 * s for s in old.config.label_scale]
    new = build_network(network_config("approach", "cpu", label_scale=scale))
    _warm_start(new, tmp_path, "approach")
    assert new.scale.tolist() == pytest.approx(scale)
    x = torch.from_numpy(np.random.default_rng(0).integers(0, 255, (2, 96, 128, 3), np.uint8))
    with torch.inference_mode():
        new.eval()
        np.testing.assert_allclose(new.predict(x, x.flip(0)), old.predict(x, x.flip(0)), atol=1e-6)
    other = build_network(network_config("approach", "cpu", channels=8))
    with pytest.raises(TrainingError, match="architecture"):
        _warm_start(other, tmp_path, "approach")


def test_a_reversed_pair_leads_back_to_pose_1():
    """--swap's reversed rows: images exchanged, and their label moves pose 2 to pose 1."""
    from control.samples import reverse
    from twin.pose import apply_difference

    rng = np.random.default_rng(3)
    labels = torch.tensor(
        np.hstack([rng.uniform(-0.03, 0.03, (6, 3)), rng.uniform(-0.2, 0.2, (6, 3))]),
        dtype=torch.float64,
    )
    images = torch.from_numpy(rng.integers(0, 255, (6, 2, 4, 5, 3), np.uint8))
    before, first = labels.clone(), images.clone()
    reverse(images, labels, np.array([0, 4]))
    for r in range(6):
        pose_2 = apply_difference(np.eye(4), before[r].numpy())
        if r in (0, 4):
            np.testing.assert_allclose(
                apply_difference(pose_2, labels[r].numpy()), np.eye(4), atol=1e-9
            )
            assert torch.equal(images[r, 0], first[r, 1]) and torch.equal(images[r, 1], first[r, 0])
        else:
            assert torch.equal(labels[r], before[r]) and torch.equal(images[r], first[r])


def test_swap_training_and_older_checkpoints(data, tmp_path):
    """A --swap run trains; a checkpoint saved before the flag existed still resumes."""
    from pydantic import ValidationError

    swapped = TrainConfig(
        task="approach", data=[str(data["B"])], epochs=1, batch_size=16, swap=True
    )
    assert np.isfinite(train(swapped, tmp_path / "swap")["train_loss"])
    plain = TrainConfig(task="approach", data=[str(data["B"])], epochs=1, batch_size=16)
    train(plain, tmp_path / "old")
    ckpt = tmp_path / "old" / "checkpoint.json"
    saved = json.loads(ckpt.read_text())
    del saved["train"]["swap"]
    ckpt.write_text(json.dumps(saved))
    train(plain.model_copy(update={"epochs": 2}), tmp_path / "old")
    assert json.loads(ckpt.read_text())["state"]["epoch"] == 2
    with pytest.raises(TrainingError, match="swap"):
        train(swapped.model_copy(update={"epochs": 2}), tmp_path / "old")
    with pytest.raises(ValidationError, match="approach only"):
        TrainConfig(task="avoid", data=[str(data["avoid"])], swap=True)


def test_bfloat16_steps_train_the_same_float32_network(data, tmp_path):
    """bfloat16 steps: float32 weights, a first-epoch loss near float32's, validation in float32."""
    plain = TrainConfig(task="approach", data=[str(data["B"])], epochs=1, batch_size=16)
    fast = plain.model_copy(update={"precision": "bfloat16"})
    a, b = train(plain, tmp_path / "f32"), train(fast, tmp_path / "bf16")
    assert b["train_loss"] == pytest.approx(a["train_loss"], rel=0.05)
    assert b["train_loss"] != a["train_loss"]
    net = load_network(tmp_path / "bf16", "approach")
    assert {p.dtype for p in net.parameters()} == {torch.float32}
    from control.samples import Split

    split = Split([data["B"]], 0.1, None, 0)
    assert evaluate(net, split, split.val, 16) == b["val"]


class _Interrupt(Exception):
    pass


def test_resume_continues_exactly(data, tmp_path):
    """A run interrupted after epoch 2 and resumed ends as a run in one go does."""
    config = TrainConfig(task="approach", data=[str(data["B"])], epochs=3, batch_size=16)

    def interrupt(record: dict) -> None:
        if record["epoch"] == 2:
            raise _Interrupt

    train(config, tmp_path / "straight")
    with pytest.raises(_Interrupt):
        train(config, tmp_path / "resumed", on_epoch=interrupt)
    train(config, tmp_path / "resumed")

    def history(name: str) -> list[dict]:
        state = json.loads((tmp_path / name / "checkpoint.json").read_text())["state"]
        return [{k: h[k] for k in ("epoch", "train_loss", "val")} for h in state["history"]]

    a, b = history("straight"), history("resumed")
    assert [h["epoch"] for h in b] == [1, 2, 3]
    for x, y in zip(a, b, strict=True):
        assert x["train_loss"] == pytest.approx(y["train_loss"], rel=1e-5)
        assert x["val"]["mae_mm"] == pytest.approx(y["val"]["mae_mm"], abs=1e-3)


def _rank_train(config: TrainConfig, out: Path, stop_after: int | None) -> None:
    """One rank's run in a spawned process group (module level: the ranks import it)."""

    def stop(record: dict) -> None:
        if record["epoch"] == stop_after:
            raise _Interrupt

    train(config, out, on_epoch=stop)


def _history(out: Path) -> list[dict]:
    return json.loads((out / "checkpoint.json").read_text())["state"]["history"]


def test_two_ranks_train_as_one_process_does(data, tmp_path):
    """`control train --nproc 2` (gloo, CPU) trains as one process with the same global batch.

    The validation errors agree within 1e-4 (BatchNorm normalises over both ranks' samples).
    The weights differ from one process's no more than one process's own differ between one
    and two threads: AdamW steps by g / sqrt(v), so float rounding on near-zero gradients
    moves a short run's weights alike either way (the first step's gradients agree to 1e-6).
    """
    import subprocess
    import sys

    from safetensors.torch import load_file

    config = TrainConfig(task="approach", data=[str(data["B"])], epochs=2, batch_size=16)
    threads = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            train(config, tmp_path / f"one{n}")
    finally:
        torch.set_num_threads(threads)
    two = tmp_path / "two"
    cmd = [sys.executable, "-m", "control.cli", "train", "approach", "--data", str(data["B"])]
    cmd += ["--epochs", "2", "--batch-size", "16", "--nproc", "2", "--out", str(two)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "best epoch" in done.stdout
    for a, b in zip(_history(tmp_path / "one2"), _history(two), strict=True):
        for key in ("position_mm", "orientation_deg"):
            assert b["val"][key] == pytest.approx(a["val"][key], rel=1e-4)

    def weights(out: Path) -> torch.Tensor:  # after the last epoch, the parameters only
        w = load_file(str(out / "checkpoint.safetensors"))
        keep = [k for k in sorted(w) if k.startswith("model.") and w[k].is_floating_point()]
        return torch.cat([w[k].flatten() for k in keep if "running" not in k])

    ranks = (weights(two) - weights(tmp_path / "one2")).norm()
    cores = (weights(tmp_path / "one1") - weights(tmp_path / "one2")).norm()
    assert 0 < ranks < 1.5 * cores


@pytest.mark.slow  # 45 s; one process resuming runs by default (test_resume_continues_exactly)
def test_two_ranks_interrupted_and_resumed_end_as_one_run(data, tmp_path):
    """Two ranks stopped after epoch 2 and started again end as two ranks in one go."""
    from functools import partial

    from torch.multiprocessing import ProcessRaisedException

    from control.distributed import spawn

    config = TrainConfig(task="approach", data=[str(data["B"])], epochs=3, batch_size=16)
    spawn(partial(_rank_train, config, tmp_path / "straight", None), 2)
    with pytest.raises(ProcessRaisedException):
        spawn(partial(_rank_train, config, tmp_path / "resumed", 2), 2)
    assert [h["epoch"] for h in _history(tmp_path / "resumed")] == [1, 2]
    spawn(partial(_rank_train, config, tmp_path / "resumed", None), 2)
    a, b = _history(tmp_path / "straight"), _history(tmp_path / "resumed")
    assert [h["epoch"] for h in b] == [1, 2, 3]
    for x, y in zip(a, b, strict=True):
        assert x["train_loss"] == pytest.approx(y["train_loss"], rel=1e-5)
        assert x["val"]["mae_mm"] == pytest.approx(y["val"]["mae_mm"], abs=1e-3)


def test_resume_refuses_other_settings(data, tmp_path):
    """A checkpoint made with another batch size is refused, naming the field."""
    train(TrainConfig(task="avoid", data=[str(data["avoid"])], epochs=1), tmp_path)
    with pytest.raises(TrainingError, match="batch_size"):
        train(
            TrainConfig(task="avoid", data=[str(data["avoid"])], epochs=1, batch_size=8), tmp_path
        )


def test_wrong_data_and_broken_files_are_named(data, tmp_path):
    """Pairs given to CNN_avoid, a missing model and a truncated weights file are reported."""
    with pytest.raises(TrainingError, match="avoid needs data with 1 image"):
        train(TrainConfig(task="avoid", data=[str(data["B"])], epochs=1), tmp_path / "x")
    with pytest.raises(CheckpointError, match="approach.json: not found"):
        load_network(tmp_path / "none", "approach")
    small = tmp_path / "small"
    generate(plan(small, "B", 4, 0, 64, 48, 4), workers=1)
    with pytest.raises(
        DatasetError, match=r"different image sizes or views: \[\(64, 48, 2\), \(128, 96, 2\)\]"
    ):
        train(TrainConfig(task="approach", data=[str(data["B"]), str(small)]), tmp_path / "m")
    assert not (tmp_path / "m").exists()
    train(TrainConfig(task="avoid", data=[str(data["avoid"])], epochs=1), tmp_path / "v")
    broken = tmp_path / "broken"
    shutil.copytree(tmp_path / "v", broken)
    weights = broken / "avoid.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="avoid.safetensors"):
        load_network(broken, "avoid")
    with pytest.raises(CheckpointError, match="holds a avoid network"):
        shutil.copy(broken / "avoid.json", broken / "approach.json")
        load_network(broken, "approach")


def test_outputs_have_the_documented_shapes():
    """Approach gives (B, 6) in metres and radians; avoid gives (B, 180) in [0, 1]."""
    from control.networks import build_network

    x = torch.from_numpy(np.random.default_rng(0).integers(0, 255, (2, 96, 128, 3), np.uint8))
    a = build_network(network_config("approach", label_scale=[0.01] * 3 + [0.05] * 3)).eval()
    v = build_network(network_config("avoid")).eval()
    with torch.inference_mode():
        assert a.predict(x, x).shape == (2, 6)
        g = v.predict(x)
    assert g.shape == (2, 180) and float(g.min()) >= 0 and float(g.max()) <= 1


def test_bad_rank_and_device_flags_are_one_line(tmp_path):
    """--nproc 0, --device cuda without a GPU, a missing set under --nproc 2: one line, exit 2."""
    import subprocess
    import sys

    base = [sys.executable, "-m", "control.cli", "train", "approach", "--out", str(tmp_path)]
    for flags, said in (
        (["--data", str(tmp_path), "--nproc", "0"], "--nproc 0: must be at least 1"),
        (["--data", str(tmp_path / "none"), "--nproc", "2"], "dataset.json: not found"),
    ):
        done = subprocess.run(base + flags, capture_output=True, text=True, timeout=120)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and said in lines[0], done.stderr
    if not torch.cuda.is_available():
        done = subprocess.run(
            base + ["--data", str(tmp_path), "--device", "cuda"], capture_output=True, text=True
        )
        assert done.returncode == 2 and "no CUDA device" in done.stderr


PAPER_BENCH = Path(__file__).resolve().parents[1] / "bench" / "paper_training.py"


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is visible")
def test_the_gpu_benchmark_without_a_gpu_says_so_in_one_line(tmp_path: Path) -> None:
    """bench/paper_training.py --device cuda with no GPU: exit 1, one line, nothing written."""
    import subprocess
    import sys

    cmd = [sys.executable, str(PAPER_BENCH), "--work", str(tmp_path / "w")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and not (tmp_path / "w").exists()
    assert proc.stderr.strip() == "error: --device cuda: no CUDA device is visible to torch"


@pytest.mark.slow  # 2-3 min: `make test-all`; the GPU run itself needs a GPU machine
def test_the_gpu_benchmark_runs_its_whole_path_on_the_cpu(tmp_path: Path) -> None:
    """The prepared GPU run, on the CPU: servo step, data and a bounded training, in its JSON."""
    import subprocess
    import sys

    out = tmp_path / "paper.json"
    cmd = [sys.executable, str(PAPER_BENCH), "--device", "cpu", "--pairs", "20"]
    cmd += ["--minutes", "0.01", "--batch-size", "4", "--workers", "2"]
    cmd += ["--work", str(tmp_path / "w"), "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result["epochs"] == 1 and len(result["curve"]) == 1
    assert result["servo_ms_device"] > 0 and result["data_s"] > 0
    assert math.isfinite(result["curve"][0]["val"]["position_mm"])
    assert (tmp_path / "w" / "train" / "curve.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("avx512_bf16", "amx", "expected"),
    [(True, False, "bfloat16"), (False, True, "bfloat16"), (False, False, "float32")],
)
def test_auto_precision_takes_bfloat16_only_where_the_cpu_has_its_units(
    monkeypatch, avx512_bf16: bool, amx: bool, expected: str
) -> None:
    """Emulated bfloat16 was 12x slower than float32 on an AVX2 CPU: auto takes float32 there."""
    from control.training import resolved_precision

    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    assert resolved_precision("auto", "cpu") == expected
    assert resolved_precision("float32", "cpu") == "float32"
    assert resolved_precision("bfloat16", "cpu") == "bfloat16"  # asked for: as asked


def test_bfloat16_on_a_cpu_without_its_units_is_warned_of(tmp_path: Path) -> None:
    """One warning line before anything runs (here the missing data ends the run, exit 2)."""
    from control.training import has_bfloat16_units

    from .conftest import run_control

    proc = run_control(
        "train", "approach", "--data", str(tmp_path / "none"), "--precision", "bfloat16"
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    warned = lines[0].startswith("warning: --precision bfloat16 on a cpu without bfloat16 units")
    assert warned == (not has_bfloat16_units("cpu"))
    assert lines[-1].startswith("error: ") and "none" in lines[-1]
