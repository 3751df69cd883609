"""The servo's inference runtime: ONNX Runtime, on networks exported through ``torch.export``.

Chosen by measurement (``bench/runtimes.py``: the same exported networks in ONNX Runtime and
OpenVINO, ``torch.export``'s program compiled by AOTInductor, TorchScript's trace-and-freeze
and eager PyTorch, taking turns in one loop): ONNX Runtime is the fastest runtime whose
outputs equal eager PyTorch's to 1e-5 (OpenVINO's default precision on a bfloat16 CPU is not
float32; AOTInductor ran the fine step in 0.91x TorchScript's time against ONNX Runtime's
0.68x, after a compile of seconds per graph), and TorchScript's tracing and freezing are
deprecated in the pinned torch.

Exporting a network method takes a few seconds, so each export is kept in a cache folder
(``$TWINSERVO_CACHE``, default ``~/.cache/twinservo``), named by a hash of the architecture
(the config's ``architecture``, every parameter's name and shape, the source files of its
module classes), the method, the input shapes and the torch version, not of the weights (nor
of the label scale, a buffer): the exporter keeps each parameter and buffer as an initializer
named after it, and a session puts its own network's values into them. The first session of
an architecture on a machine pays for the export; later ones, trained or not, load the graph
in milliseconds. Every other architecture, input shape or edit of a network's code is another
file (7 MB at the cpu preset, 72 MB at the paper preset), so the cache keeps the most recently
used files within :data:`CACHE_BYTES`.
"""

from __future__ import annotations

import atexit
import contextlib
import copy
import hashlib
import io
import logging
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
import torch.nn.functional as F
from google.protobuf.message import DecodeError
from onnx import numpy_helper
from onnxscript import optimizer
from torch import nn

from perception.files import replacing

#: ONNX Runtime runs a CPU convolution in its blocked channel layout (NCHWc) only when its input
#: channels are a multiple of the SIMD block (16 floats with AVX-512, 8 with AVX2); any other
#: takes a slower generic path. CNN_approach's first head convolution (81 correlation and 16
#: redirect channels) takes 1.7x the time of its zero-padded form there (ORT's profiler).
BLOCK = 16

#: The exports kept in the cache, most recently used first [bytes]: every graph the cpu and
#: the paper preset's networks need (about 250 MB) and room for a few more.
CACHE_BYTES = 512 * 2**20


def cache_dir() -> Path:
    """Where exported networks are kept."""
    root = os.environ.get("TWINSERVO_CACHE") or Path.home() / ".cache" / "twinservo"
    return Path(root) / "onnx"


def _key(net: nn.Module, method: str, inputs: tuple[torch.Tensor, ...]) -> str:
    """A hash of everything the exported graph depends on but the weights' values."""
    h = hashlib.sha256(f"{type(net).__name__}.{method} torch {torch.__version__}".encode())
    config = getattr(net, "config", None)
    h.update(repr(getattr(config, "architecture", config)).encode())
    for t in inputs:
        h.update(f"{tuple(t.shape)} {t.dtype}".encode())
    for name, value in net.state_dict().items():
        h.update(f"{name} {tuple(value.shape)} {value.dtype}".encode())
    for path in _sources(net):  # an edited forward (same shapes) is another graph
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def _sources(net: nn.Module) -> list[Path]:
    """The source files of ``net``'s module classes outside torch (its version is hashed)."""
    files = set()
    for m in net.modules():
        name = getattr(sys.modules.get(type(m).__module__), "__file__", None)
        if name is not None and not type(m).__module__.startswith("torch."):
            files.add(Path(name))
    return sorted(files)


class _Method(nn.Module):
    """One method of a network as ``forward``, so that it can be exported."""

    def __init__(self, net: nn.Module, method: str) -> None:
        super().__init__()
        self.net, self.method = net, method

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return getattr(self.net, self.method)(*inputs)


def export(net: nn.Module, method: str, inputs: tuple[torch.Tensor, ...]) -> Path:
    """``net.method`` on inputs shaped as ``inputs``, as an ONNX file in the cache.

    Written under a temporary name and renamed, so an interrupted export leaves no file that a
    later session would load. A new file makes room for itself (:func:`_prune`); a file used
    is marked as used now. A cache that cannot be written (a read-only home on a robot's
    computer) is no reason to stop: the file goes to a temporary folder for this process,
    with one line that says so.
    """
    name = f"{type(net).__name__}-{method}-{_key(net, method, inputs)}.onnx"
    cache = cache_dir()
    path = _FALLBACK.get(cache, cache) / name
    if path.is_file():
        with contextlib.suppress(OSError):  # a read-only cache still serves its files
            os.utime(path)
        return path
    print(  # a few seconds without output would look like a hang
        f"exporting {type(net).__name__}.{method} for ONNX Runtime (once per machine) to {path}",
        file=sys.stderr,
    )
    data = _exported(net, method, inputs)
    try:
        return _store(path, data)
    except OSError as err:
        if cache in _FALLBACK:  # the temporary folder itself failed: nowhere left to write
            raise
        return _store(_fall_back(cache, err.strerror or str(err)) / name, data)


def _exported(net: nn.Module, method: str, inputs: tuple[torch.Tensor, ...]) -> bytes:
    """The unoptimised ONNX graph of ``net.method``, serialised."""
    quiet = logging.getLogger("torch.onnx")  # its notes on operators we do not use
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        with (
            contextlib.redirect_stdout(io.StringIO()),
            warnings.catch_warnings(),
            torch.inference_mode(False),
        ):
            warnings.simplefilter("ignore")
            # Unoptimised: every parameter stays an initializer of its own name. The optimiser
            # (which folds BatchNorm into the weights) runs when a session loads it.
            program = torch.onnx.export(
                _Method(net, method).eval(), inputs, dynamo=True, optimize=False
            )
        return program.model_proto.SerializeToString()
    finally:
        quiet.setLevel(level)


def _store(path: Path, data: bytes) -> Path:
    """``data`` written to ``path`` through a temporary name, then room made for it."""
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    _prune(path)
    return path


#: Caches that could not be written, each with the temporary folder that serves this process
#: instead (:func:`_fall_back`), so later exports neither retry the cache nor export again.
_FALLBACK: dict[Path, Path] = {}


def _fall_back(cache: Path, reason: str) -> Path:
    """A temporary folder for this process's exports in place of ``cache``, removed at exit."""
    folder = Path(tempfile.mkdtemp(prefix="twinservo-onnx-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    _FALLBACK[cache] = folder
    print(
        f"cannot write the export cache {cache} ({reason}): exports go to {folder} for this "
        "run; set TWINSERVO_CACHE to a writable folder to keep them",
        file=sys.stderr,
    )
    return folder


def _prune(new: Path) -> None:
    """Delete the least recently used exports beside ``new`` beyond :data:`CACHE_BYTES`.

    ``new`` stays whatever its size. Another process pruning at the same time may have
    deleted a file first; one that loads a file just deleted exports it again
    (:func:`onnx_model`).
    """
    files = []
    for f in new.parent.glob("*.onnx"):
        if f.name.startswith("."):  # another process's export, not yet renamed into place
            continue
        with contextlib.suppress(FileNotFoundError):
            st = f.stat()
            files.append((f != new, -st.st_mtime, st.st_size, f))  # new first, then by use
    total = 0
    for other, _, size, f in sorted(files):
        total += size
        if other and total > CACHE_BYTES:
            f.unlink(missing_ok=True)


class _ZeroChannels(nn.Module):
    """Appends ``n`` zero channels to a (B, C, H, W) input."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.pad(x, (0, 0, 0, 0, 0, self.n))


def aligned(net: nn.Module) -> nn.Module:
    """``net``, or a copy whose convolutions take a multiple of :data:`BLOCK` input channels.

    Each such convolution gets zero input channels and zero weights for them, so its outputs
    are the same sums (to rounding); the image's three-channel convolution, which ONNX Runtime
    blocks as it is, stays. The caller's network is never changed.
    """

    def odd(m: nn.Module) -> bool:
        if not isinstance(m, nn.Conv2d) or m.groups != 1:
            return False
        return m.in_channels > BLOCK and m.in_channels % BLOCK != 0

    if not any(odd(m) for m in net.modules()):
        return net
    net = copy.deepcopy(net)
    for name, conv in [(n, m) for n, m in net.named_modules() if odd(m)]:
        extra = -conv.in_channels % BLOCK
        wide = nn.Conv2d(
            conv.in_channels + extra,
            conv.out_channels,
            conv.kernel_size,
            conv.stride,
            conv.padding,
            conv.dilation,
            bias=conv.bias is not None,
            padding_mode=conv.padding_mode,
            dtype=conv.weight.dtype,
        )
        with torch.no_grad():
            wide.weight.copy_(F.pad(conv.weight, (0, 0, 0, 0, 0, extra)))
            if conv.bias is not None:
                wide.bias.copy_(conv.bias)
        parent, _, child = name.rpartition(".")
        setattr(net.get_submodule(parent), child, nn.Sequential(_ZeroChannels(extra), wide))
    return net


def onnx_model(net: nn.Module, method: str, inputs: tuple[torch.Tensor, ...]) -> bytes:
    """The optimised ONNX graph of ``net.method`` (:func:`aligned`) with its weights.

    Raises:
        RuntimeError: as :func:`_with_weights`.
    """
    net = aligned(net)
    path = export(net, method, inputs)
    try:
        return _with_weights(path, _Method(net, method))
    except (DecodeError, FileNotFoundError):  # damaged, or pruned by another process: again
        path.unlink(missing_ok=True)
        return _with_weights(export(net, method, inputs), _Method(net, method))


def _dtype(init: onnx.TensorProto) -> np.dtype:
    return np.dtype(onnx.helper.tensor_dtype_to_np_dtype(init.data_type))


def _with_weights(path: Path, module: nn.Module) -> bytes:
    """The cached graph with ``module``'s parameters and buffers, then optimised.

    onnxscript's optimiser (what ``torch.onnx.export`` runs by default) folds the constants,
    the casts and BatchNorm: without it ONNX Runtime ran the networks 1.1-1.3x slower than
    TorchScript, with it 0.75-0.9x (bench/runtimes.py). It takes tens of milliseconds.

    Raises:
        RuntimeError: an initializer that is no tensor of ``module`` of the same shape (the
            graph would run other weights than the module's).
    """
    model = onnx.load(str(path))
    state = module.state_dict()
    for i, init in enumerate(model.graph.initializer):
        value = state.get(init.name)
        array = None if value is None else value.detach().cpu().contiguous().numpy()
        if array is None or array.shape != tuple(init.dims) or array.dtype != _dtype(init):
            raise RuntimeError(f"{path}: initializer {init.name!r} is not a tensor of the network")
        model.graph.initializer[i].CopyFrom(numpy_helper.from_array(array, init.name))
    return optimizer.optimize(model).SerializeToString()


def prepared(
    net: nn.Module, method: str, *inputs: torch.Tensor, device: str = "cpu"
) -> Callable[..., torch.Tensor]:
    """``net.method`` as the servo runs it on ``device``: ONNX Runtime on the CPU, else eager.

    ONNX Runtime's CPU build has no GPU provider, and on a GPU torch's own kernels are the
    fast path: for any device but ``"cpu"`` (``cuda``, ``cuda:1``; ``cpu:0`` takes the same
    path on the CPU, which is how it is tested without a GPU) the method runs eagerly there,
    in eval mode. Either way the function takes and returns CPU tensors.
    """
    return compiled(net, method, *inputs) if device == "cpu" else eager(net, method, device)


def eager(net: nn.Module, method: str, device: str) -> Callable[..., torch.Tensor]:
    """``net.method`` in eval mode on ``device`` (moved there), taking and returning CPU tensors."""
    net = net.to(device).eval()
    fn = getattr(net, method)

    def run(*x: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return fn(*(t.to(device) for t in x)).cpu()

    return run


def compiled(
    net: nn.Module, method: str, *inputs: torch.Tensor, threads: int = 1
) -> Callable[..., torch.Tensor]:
    """``net.method`` (in eval mode) run by ONNX Runtime, for inputs shaped as ``inputs``.

    The returned function takes and returns CPU tensors, like the method itself.
    """
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = threads
    options.log_severity_level = 3  # errors only: its graph optimiser's notes are not ours
    model = onnx_model(net, method, inputs)
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]

    def run(*x: torch.Tensor) -> torch.Tensor:
        feed = {n: np.ascontiguousarray(t.numpy()) for n, t in zip(names, x, strict=True)}
        return torch.from_numpy(session.run(None, feed)[0])

    return run
