"""The servo's inference runtime: one cached export per architecture, each network's own weights."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from torch import nn

from control import runtime


class _Small(nn.Module):
    """A convolution, BatchNorm and a linear layer: what the optimiser folds."""

    def __init__(self) -> None:
        super().__init__()
        self.conv, self.bn, self.fc = nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4), nn.Linear(4 * 6 * 6, 5)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.relu(self.bn(self.conv(x))).flatten(1))


def _trained(seed: int) -> _Small:
    torch.manual_seed(seed)
    net = _Small()
    with torch.no_grad():  # BatchNorm statistics of its own, as after training
        net.bn.running_mean.uniform_(-1, 1)
        net.bn.running_var.uniform_(0.5, 2)
    return net.eval()


def test_one_export_serves_networks_of_other_weights(tmp_path: Path, monkeypatch) -> None:
    """Two networks of one architecture share one cached graph; each runs its own weights."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    x = torch.randn(2, 3, 8, 8)
    a, b = _trained(0), _trained(1)
    run_a, run_b = runtime.compiled(a, "predict", x), runtime.compiled(b, "predict", x)
    assert len(list((tmp_path / "onnx").glob("*.onnx"))) == 1
    assert not list((tmp_path / "onnx").glob(".*partial*"))
    with torch.inference_mode():
        torch.testing.assert_close(run_a(x), a.predict(x), atol=1e-5, rtol=0)
        torch.testing.assert_close(run_b(x), b.predict(x), atol=1e-5, rtol=0)
        assert (a.predict(x) - b.predict(x)).abs().max() > 0.1


def test_a_graph_that_is_not_the_networks_is_refused(tmp_path: Path, monkeypatch) -> None:
    """A cached file whose initializers do not match the network raises, naming the tensor."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    x = torch.randn(1, 3, 8, 8)
    path = runtime.export(_trained(0), "predict", (x,))
    other = _trained(0)
    other.fc = nn.Linear(4 * 6 * 6, 7)
    with pytest.raises(RuntimeError, match="initializer 'net.fc.weight' is not a tensor"):
        runtime._with_weights(path, runtime._Method(other, "predict"))


def test_a_failed_export_leaves_no_file(tmp_path: Path, monkeypatch) -> None:
    """An exporter error: nothing in the cache that a later session would load."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))

    def boom(*_a, **_k):
        raise RuntimeError("exporter failed")

    monkeypatch.setattr(torch.onnx, "export", boom)
    with pytest.raises(RuntimeError, match="exporter failed"):
        runtime.export(_trained(0), "predict", (torch.randn(1, 3, 8, 8),))
    assert list(tmp_path.rglob("*")) == []


def test_a_damaged_cache_file_is_exported_again(tmp_path: Path, monkeypatch) -> None:
    """A cache file that is not ONNX (a full disk, a copy gone wrong) is replaced, not fatal."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    x, net = torch.randn(1, 3, 8, 8), _trained(2)
    path = runtime.export(net, "predict", (x,))
    path.write_bytes(b"\x00not onnx\xff" * 10)
    run = runtime.compiled(net, "predict", x)
    with torch.inference_mode():
        torch.testing.assert_close(run(x), net.predict(x), atol=1e-5, rtol=0)
    assert path.stat().st_size > 1000


def test_a_cache_that_cannot_be_written_falls_back_to_a_temporary_folder(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    """The servo still runs its own network; one line names the cache and the way out."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TWINSERVO_CACHE", str(blocker / "cache"))
    monkeypatch.setattr(runtime, "_FALLBACK", {})
    x, net = torch.randn(1, 3, 8, 8), _trained(5)
    run = runtime.compiled(net, "predict", x)
    runtime.compiled(net, "predict", x)  # served from the temporary folder: not exported again
    with torch.inference_mode():
        torch.testing.assert_close(run(x), net.predict(x), atol=1e-5, rtol=0)
    err = capsys.readouterr().err
    assert err.count("exporting") == 1
    said = [line for line in err.splitlines() if "cannot write" in line]
    assert len(said) == 1 and str(blocker / "cache" / "onnx") in said[0]
    assert "Not a directory" in said[0] and "TWINSERVO_CACHE" in said[0]
    scratch = runtime._FALLBACK[blocker / "cache" / "onnx"]
    assert len(list(scratch.glob("*.onnx"))) == 1 and blocker.read_text() == "not a folder"


def test_the_cache_keeps_the_most_recently_used_exports_within_its_budget(
    tmp_path: Path, monkeypatch
) -> None:
    """A new export deletes the least recently used files beyond CACHE_BYTES, never itself."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    sizes = [torch.randn(1 + k, 3, 8, 8) for k in range(3)]  # three batch sizes: three files
    a, b = (runtime.export(_trained(0), "predict", (x,)) for x in sizes[:2])
    monkeypatch.setattr(runtime, "CACHE_BYTES", a.stat().st_size + b.stat().st_size + 10)
    past = a.stat().st_mtime - 100
    os.utime(a, (past, past))
    os.utime(b, (past - 10, past - 10))  # b used longest ago
    assert runtime.export(_trained(0), "predict", (sizes[0],)) == a  # a used now
    c = runtime.export(_trained(0), "predict", (sizes[2],))
    assert sorted((tmp_path / "onnx").glob("*.onnx")) == sorted([a, c])
    monkeypatch.setattr(runtime, "CACHE_BYTES", 1)
    writing = tmp_path / "onnx" / ".another.4242.partial.onnx"  # another process's export
    writing.write_bytes(b"0" * 64)
    d = runtime.export(_trained(0), "predict", (torch.randn(4, 3, 8, 8),))
    assert sorted((tmp_path / "onnx").glob("*.onnx")) == sorted([d, writing])
    writing.unlink()
    run = runtime.compiled(_trained(0), "predict", sizes[1])  # pruned: exported again
    with torch.inference_mode():
        torch.testing.assert_close(run(sizes[1]), _trained(0).predict(sizes[1]), atol=1e-5, rtol=0)


def test_prepared_runs_onnx_on_the_cpu_and_eager_elsewhere(tmp_path: Path, monkeypatch) -> None:
    """On the CPU the ONNX Runtime export; on any other device torch's kernels, same numbers."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    x, net = torch.randn(1, 3, 8, 8), _trained(3)
    on_cpu = runtime.prepared(net, "predict", x, device="cpu")
    assert len(list((tmp_path / "onnx").glob("*.onnx"))) == 1
    # the eager path as it runs on a GPU, here on the CPU: inputs moved, CPU tensors back
    elsewhere = runtime.eager(_trained(3), "predict", "cpu")
    with torch.inference_mode():
        torch.testing.assert_close(on_cpu(x), net.predict(x), atol=1e-5, rtol=0)
        torch.testing.assert_close(elsewhere(x), net.predict(x), atol=1e-6, rtol=0)


_EDITED = """import torch
from torch import nn


class Net(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc = nn.Linear(4, 3)

    def predict(self, x):
        return self.fc(x){}
"""


def test_an_edited_forward_is_exported_again(tmp_path: Path, monkeypatch) -> None:
    """Same parameters, other code: a new cache entry, which runs the new code."""
    import importlib

    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path / "cache"))
    monkeypatch.syspath_prepend(str(tmp_path))
    x, outputs, module = torch.randn(2, 4), [], None
    for tail in ("", " * 2.0"):
        (tmp_path / "_edited_net.py").write_text(_EDITED.format(tail))
        module = importlib.reload(module) if module else importlib.import_module("_edited_net")
        torch.manual_seed(0)
        net = module.Net().eval()
        outputs.append(runtime.compiled(net, "predict", x)(x))
    assert len(list((tmp_path / "cache" / "onnx").glob("*.onnx"))) == 2
    torch.testing.assert_close(outputs[1], 2 * outputs[0], atol=1e-5, rtol=0)


class _Wide(nn.Module):
    """An image convolution, then one of 97 input channels (as CNN_approach's head has)."""

    def __init__(self) -> None:
        super().__init__()
        self.image, self.odd = nn.Conv2d(3, 97, 3, bias=False), nn.Conv2d(97, 8, 3, padding=1)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        return self.odd(torch.relu(self.image(x)))


def test_convolutions_are_padded_to_the_runtimes_block_with_the_same_outputs(
    tmp_path: Path, monkeypatch
) -> None:
    """Every convolution the runtime runs takes a multiple of 16 channels (or the image's 3)."""
    import onnx

    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    torch.manual_seed(4)
    net, x = _Wide().eval(), torch.randn(2, 3, 10, 12)
    copy = runtime.aligned(net)
    assert (net.odd.in_channels, copy.odd[1].in_channels) == (97, 112)  # the caller's as it was
    small = _trained(0)
    assert runtime.aligned(small) is small  # nothing to pad: no copy
    model = onnx.load_from_string(runtime.onnx_model(net, "predict", (x,)))
    weights = {i.name: tuple(i.dims) for i in model.graph.initializer}
    inputs = sorted(weights[n.input[1]][1] for n in model.graph.node if n.op_type == "Conv")
    assert inputs == [3, 112]
    run = runtime.compiled(net, "predict", x)
    with torch.inference_mode():
        torch.testing.assert_close(copy.predict(x), net.predict(x), atol=1e-5, rtol=0)
        torch.testing.assert_close(run(x), net.predict(x), atol=1e-5, rtol=0)


def _policy_step(device: str) -> tuple:
    """The shipped policy's Δx and G for one seeded pair of images, its networks on ``device``."""
    import numpy as np

    from control.policies import LearnedPolicy

    rng = np.random.default_rng(0)
    policy = LearnedPolicy.load(device=device)
    w, h = policy.image_size
    goal, current = (rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for _ in range(2))
    # an obstacle in the scene: CNN_avoid runs on the policy's worker thread, on either path
    target, obstacle = SimpleNamespace(kind="box", role="target"), SimpleNamespace(role="obstacle")
    world = SimpleNamespace(scene=SimpleNamespace(target=target, objects=[target, obstacle]))
    out = policy.act(current, goal, world)
    return out.v_g, out.safety()


def test_the_learned_policy_on_the_eager_path_gives_the_onnx_step() -> None:
    """The path a GPU takes (any device but "cpu"; here "cpu:0"): the same Δx and G."""
    import numpy as np

    onnx_dx, onnx_g = _policy_step("cpu")
    eager_dx, eager_g = _policy_step("cpu:0")
    np.testing.assert_allclose(eager_dx, onnx_dx, atol=1e-5)
    np.testing.assert_allclose(eager_g, onnx_g, atol=1e-5)
    assert np.abs(onnx_dx).max() > 1e-3  # a real step, not zeros on both sides


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_the_learned_policy_on_cuda_gives_the_cpu_step() -> None:
    """The shipped networks on the GPU: the same Δx and G as ONNX Runtime's to 1e-4."""
    import numpy as np

    (cpu_dx, cpu_g), (gpu_dx, gpu_g) = _policy_step("cpu"), _policy_step("cuda")
    np.testing.assert_allclose(gpu_dx, cpu_dx, atol=1e-4)
    np.testing.assert_allclose(gpu_g, cpu_g, atol=1e-4)


def test_networks_that_differ_in_label_scale_share_their_graphs(
    tmp_path: Path, monkeypatch
) -> None:
    """One export per method for the coarse and the fine CNN_approach, each its own scale.

    They share an architecture; the fine network's labels spread less.
    """
    from control.networks import ApproachNet, SessionApproach, network_config

    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))

    def net(scale: float) -> ApproachNet:
        torch.manual_seed(0)  # the same weights: only the scale differs
        return ApproachNet(network_config("approach", label_scale=[scale] * 6)).eval()

    coarse, fine = net(0.02), net(0.007)
    images = torch.randint(0, 256, (2, 1, 96, 128, 3), dtype=torch.uint8)
    readings = []
    for net in (coarse, fine):
        session = SessionApproach(net, readings=("one_way",))
        session.set_goal(images[1])
        readings.append(session.one_way(images[0]))
        with torch.inference_mode():
            torch.testing.assert_close(
                readings[-1], net.predict(images[0], images[1])[0], atol=1e-5, rtol=0
            )
    assert len(list((tmp_path / "onnx").glob("*.onnx"))) == 2  # encode and to_goal, once each
    torch.testing.assert_close(readings[0] / 0.02, readings[1] / 0.007, atol=1e-5, rtol=1e-4)
