"""Inference runtimes for the servo's networks, measured against TorchScript's trace-and-freeze.

Usage: .venv/bin/python bench/runtimes.py [--repeats 300] [--json bench/results/runtimes.json]

The shipped CNN_approach (fine) and CNN_avoid, exported by ``torch.export`` (the ONNX exporter,
``dynamo=True``) and optimised as the servo's runtime loads them (control/runtime.py), run by
ONNX Runtime (the servo's runtime) and by OpenVINO (f32, and OpenVINO's default precision on
this CPU); ``torch.export``'s own program, run as a module and compiled ahead of time by
AOTInductor (weights frozen in; where it compiles: it needs a C++ compiler); TorchScript's
trace-and-freeze form (what the servo ran before; deprecated in the pinned torch) and eager
PyTorch beside them. One thread each, the same inputs, taking turns in one loop, so the
ratios to TorchScript hold on other machines. Each output is compared with eager's. Steps,
each one call as the servo makes it: the coarse step (encode the current image, compare with
the goal's features: batch 1), the fine step (encode, compare both ways: batch 2), CNN_avoid's
prediction. Targets (issue 18): the chosen runtime's fine step <= 0.6x TorchScript's, outputs
equal to eager's to 1e-5.
OpenVINO needs ``pip install -e '.[runtimes]'`` (``make bench`` installs it); a runtime not
installed is skipped.
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.results_io import write_json  # noqa: E402
from control.checkpoint import SHIPPED, load_network  # noqa: E402
from control.networks import _inference_copy  # noqa: E402
from control.runtime import _Method, onnx_model  # noqa: E402

STEPS = ("coarse step", "fine step", "avoid")
SERVO = "onnxruntime"  # what control/runtime.py runs
EQUAL = 1e-5


def _freeze(net: torch.nn.Module, method: str, *inputs: torch.Tensor) -> torch.jit.ScriptModule:
    """TorchScript's trace-and-freeze (BatchNorm folded) of a channels-last copy of ``net``.

    The form the servo ran before ONNX Runtime, at its fastest; deprecated in the pinned torch.
    The tracer's note that the correlation's choice of form is fixed in the trace is silenced:
    the input shapes are fixed too.
    """
    net = copy.deepcopy(net).to(memory_format=torch.channels_last)
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        return torch.jit.freeze(torch.jit.trace(_Method(net, method).eval(), inputs))


def _ort(path: Path) -> Callable[..., np.ndarray]:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    so.log_severity_level = 3
    s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    names = [i.name for i in s.get_inputs()]
    return lambda *x: s.run(None, dict(zip(names, x, strict=True)))[0]


def _openvino(path: Path, precision: str | None) -> Callable[..., np.ndarray]:
    import openvino as ov

    cfg = {"INFERENCE_NUM_THREADS": 1, "PERFORMANCE_HINT": "LATENCY"}
    if precision is not None:
        cfg["INFERENCE_PRECISION_HINT"] = precision
    request = ov.Core().compile_model(str(path), "CPU", cfg).create_infer_request()
    return lambda *x: request.infer(list(x))[0]


def _steps(fine, avoid, image, goal) -> tuple[dict[str, dict[str, Callable]], dict[str, float]]:
    """Every runtime's three steps, each a call returning a NumPy array, and compile times.

    Each step is one method of the network, as the servo runs it (control/networks.py): the
    current image and the goal's features in, Δx out. The second dict holds the seconds per
    graph of each runtime that compiles ahead of time.
    """
    f, a = _inference_copy(fine), _inference_copy(avoid)
    with torch.inference_mode():
        g = f.encode(goal)
    methods = {
        "coarse step": (f, "to_goal"),
        "fine step": (f, "both_ways"),
        "avoid": (a, "predict"),
    }
    inputs = {"coarse step": (image, g), "fine step": (image, g), "avoid": (image,)}

    def torch_step(fn: Callable[..., torch.Tensor], s: str) -> Callable[[], np.ndarray]:
        def run() -> np.ndarray:
            with torch.inference_mode():
                return fn(*inputs[s]).numpy()

        return run

    runs = {
        "eager": {s: torch_step(getattr(n, m), s) for s, (n, m) in methods.items()},
        "torchscript": {
            s: torch_step(_freeze(n, m, *inputs[s]), s) for s, (n, m) in methods.items()
        },
    }
    folder = Path(tempfile.mkdtemp(prefix="twinservo-runtimes-"))
    programs = {s: _program(n, m, inputs[s]) for s, (n, m) in methods.items()}
    compile_s: dict[str, float] = {}
    runs["torch.export"] = {s: torch_step(p.module(), s) for s, p in programs.items()}
    try:
        started = time.perf_counter()
        compiled = {s: _aoti(p, folder / f"{s.replace(' ', '_')}.pt2") for s, p in programs.items()}
        compile_s = {"aotinductor": (time.perf_counter() - started) / len(programs)}
        runs["aotinductor"] = {s: torch_step(fn, s) for s, fn in compiled.items()}
    except Exception as err:  # noqa: BLE001 - "where it compiles here": say why it did not
        first_line = str(err).partition("\n")[0]
        print(f"aotinductor skipped: {type(err).__name__}: {first_line}")
    paths = {}
    for s, (n, m) in methods.items():  # the graphs the servo's runtime loads (control.runtime)
        paths[s] = folder / f"{type(n).__name__}_{m}.onnx"
        paths[s].write_bytes(onnx_model(n, m, inputs[s]))
    arrays = {s: tuple(t.numpy() for t in x) for s, x in inputs.items()}
    makers: dict[str, Callable[[Path], Callable[..., np.ndarray]]] = {}
    if importlib.util.find_spec("onnxruntime"):
        makers["onnxruntime"] = _ort
    if importlib.util.find_spec("openvino"):
        makers["openvino f32"] = lambda p: _openvino(p, "f32")
        makers["openvino default"] = lambda p: _openvino(p, None)
    for name, make in makers.items():
        runs[name] = {s: _bound(make(p), arrays[s]) for s, p in paths.items()}
    return runs, compile_s


def _program(net: torch.nn.Module, method: str, inputs: tuple) -> torch.export.ExportedProgram:
    """``torch.export``'s program of ``net.method`` (eval mode, no autograd)."""
    with torch.no_grad():
        return torch.export.export(_Method(net, method).eval(), inputs)


def _aoti(program: torch.export.ExportedProgram, path: Path) -> Callable[..., torch.Tensor]:
    """AOTInductor's ahead-of-time compiled form of ``program`` (weights frozen in: faster here).

    Inductor writes C++ and builds it with the machine's compiler (gcc here).
    """
    with torch._inductor.config.patch(freezing=True), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch's own use of its pytree API
        package = torch._inductor.aoti_compile_and_package(program, package_path=str(path))
    return torch._inductor.aoti_load_package(package)


def _bound(fn: Callable[..., np.ndarray], x: tuple[np.ndarray, ...]) -> Callable[[], np.ndarray]:
    """``fn`` on ``x``, as a call of no arguments."""
    return lambda: fn(*x)


def table(result: dict) -> str:
    """The printed table of a result."""
    rows = result["runtimes"]
    lines = [
        f"inference per step, 1 thread, median of {result['repeats']} taking turns (ms); "
        f"ratio to TorchScript in the same run; max |output - eager|",
        f"  {'runtime':<17}" + "".join(f"{s:>24}" for s in STEPS),
    ]
    ts = rows["torchscript"]
    for name, r in rows.items():
        cells = "".join(
            f"{r[s]['ms']:8.3f} {r[s]['ms'] / ts[s]['ms']:5.2f}x {r[s]['max_diff']:8.1e}"
            for s in STEPS
        )
        lines.append(f"  {name:<17}{cells}")
    lines.append(
        f"  equal to eager within {EQUAL:g}: "
        + ", ".join(n for n, r in rows.items() if all(r[s]["max_diff"] <= EQUAL for s in STEPS))
    )
    for name, seconds in result.get("compile_s_per_graph", {}).items():
        lines.append(f"  {name}: {seconds:.0f} s to compile each graph ahead of time")
    lines.append(f"  target: the servo's runtime ({SERVO}) fine step <= 0.6x TorchScript's")
    return "\n".join(lines)


def main() -> None:
    """Time every runtime's steps in turn, print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "runtimes.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    fine = load_network(SHIPPED, "approach", "approach_fine")
    avoid = load_network(SHIPPED, "avoid")
    c = fine.config
    rng = np.random.default_rng(0)
    image, goal = (
        torch.from_numpy(rng.integers(0, 256, (1, c.height, c.width, 3), dtype=np.uint8))
        for _ in range(2)
    )
    runs, compile_s = _steps(fine, avoid, image, goal)
    reference = {s: fn() for s, fn in runs["eager"].items()}
    times: dict[str, dict[str, list[float]]] = {n: {s: [] for s in STEPS} for n in runs}
    for _ in range(10):
        for steps in runs.values():
            for fn in steps.values():
                fn()
    for _ in range(args.repeats):
        for name, steps in runs.items():
            for s, fn in steps.items():
                t = time.perf_counter()
                fn()
                times[name][s].append((time.perf_counter() - t) * 1000)
    result = {
        "benchmark": "runtimes",
        "repeats": args.repeats,
        "compile_s_per_graph": compile_s,
        "versions": {
            m: __import__(m).__version__
            for m in ("torch", "onnxruntime", "openvino")
            if importlib.util.find_spec(m)
        },
        "runtimes": {
            name: {
                s: {
                    "ms": float(np.median(times[name][s])),
                    "max_diff": float(np.abs(runs[name][s]() - reference[s]).max()),
                }
                for s in STEPS
            }
            for name in runs
        },
    }
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    main()
