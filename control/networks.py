"""CNN_approach and CNN_avoid (paper §4.1-4.2) in plain PyTorch.

CNN_approach follows FlowNetC (the correlation variant of FlowNet, which FlowNet 2.0 stacks):
a feature tower shared by both images down to 1/8 resolution, a correlation layer comparing
every feature of Image 1 with Image 2's features within a window of displacements, a 1x1
"redirect" of Image 1's features beside it, and further strided convolutions. The flattened
map (flattened, not pooled: where things are in the image is the signal) feeds two fully
connected layers and the 6-D output Δx. CNN_avoid runs the same tower and strided convolutions
(FlowNetS-style, one image) and ends in 180 sigmoids, one per measuring point of eq. (1).

Outputs of CNN_approach are in units of ``label_scale`` (the per-axis spread of the training
labels), so the six axes weigh alike in the squared-error loss; :meth:`ApproachNet.predict`
returns metres and radians.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from .runtime import prepared

#: Preset sizes: ``cpu`` measured on the 2-core machine (bench/networks.py), ``paper`` as
#: FlowNetC and the paper (VGA input, 64-channel first layer, 2,048-wide fully connected layers).
PRESETS: dict[str, dict] = {
    "cpu": {"width": 128, "height": 96, "channels": 16, "fc": 512, "max_displacement": 4},
    "paper": {
        "width": 640,
        "height": 480,
        "channels": 64,
        "fc": 2048,
        "max_displacement": 10,
        "pool": [2, 2],  # 512 channels x 2 x 2 = the paper's 2,048 inputs of the FC layer
    },
}


class NetworkConfig(BaseModel):
    """Shape of one network; saved beside its weights."""

    model_config = ConfigDict(extra="forbid")

    task: Literal["approach", "avoid"]
    preset: Literal["cpu", "paper"] = "cpu"
    width: int = Field(gt=0, description="input image width [px]")
    height: int = Field(gt=0, description="input image height [px]")
    channels: int = Field(gt=0, description="width of the first convolution")
    fc: int = Field(gt=0, description="width of the two fully connected layers")
    max_displacement: int = Field(ge=1, description="correlation window radius [1/8 px]")
    outputs: int = Field(gt=0, description="6 for approach, 180 for avoid")
    pool: list[int] | None = Field(
        None, description="average-pool the 1/32 map to this (rows, columns) before the FC"
    )
    label_scale: list[float] | None = Field(None, description="[m, m, m, rad, rad, rad]")

    @property
    def architecture(self) -> dict:
        """What an exported graph depends on (:mod:`control.runtime`): all but ``label_scale``.

        The label scale is the value of a buffer, swapped into a graph like every weight, so a
        fine-tuned network (whose labels spread less) or one trained on other data runs the
        graph exported for any network of its shape.
        """
        return self.model_dump(exclude={"label_scale"})


def network_config(task: str, preset: str = "cpu", **overrides) -> NetworkConfig:
    """The config of a preset, with any field overridden."""
    outputs = 6 if task == "approach" else 180
    return NetworkConfig(task=task, preset=preset, outputs=outputs, **PRESETS[preset] | overrides)


def _conv(cin: int, cout: int, k: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(0.1, inplace=True),
    )


def correlation(f1: torch.Tensor, f2: torch.Tensor, d: int) -> torch.Tensor:
    """FlowNetC's correlation: (B, (2d+1)², H, W) channel means of f1 · shifted f2.

    Channel ``i (2d+1) + j`` holds ``mean_c f1[c, y, x] f2[c, y + i - d, x + j - d]`` (zero
    outside f2). It is computed from matrix products of f1's positions with f2's, from which
    each position's window is gathered: a dozen times faster to train than 81 shifted products
    (whose backward allocates a padded gradient per shift). Two forms compute the same sums,
    and the one that multiplies fewer pairs runs: every position against every position
    (:func:`_all_pairs`; the cpu preset's 12 x 16 map, where the window spans most rows) or each
    row against its 2d+1 neighbouring rows (:func:`_row_bands`; the paper preset's 60 x 80 map
    with d = 10: 42 % of the products).
    """
    b, c, h, w = f1.shape
    if (2 * d + 1) * (w + _zeros(w)) < h * w + _zeros(h * w):
        return _row_bands(f1, f2, d)
    return _all_pairs(f1, f2, d)


def _zeros(n: int) -> int:
    """Zero columns that fill a product's rows of ``n`` to a multiple of 16 floats.

    With one zero (193 columns) the CPU's matrix products rounded differently from run to run,
    and training was not repeatable to the last digit.
    """
    return 16 - n % 16


def _all_pairs(f1: torch.Tensor, f2: torch.Tensor, d: int) -> torch.Tensor:
    """:func:`correlation` from one (H W) x (H W + z) product per sample.

    A displacement outside f2 reads one of the z zero columns. The product is 0.16 MB per
    sample at the cpu preset.
    """
    b, c, h, w = f1.shape
    k, zeros = 2 * d + 1, _zeros(h * w)
    y, x, s = (torch.arange(n, device=f1.device) for n in (h, w, k))
    rows = y.view(h, 1, 1, 1) + s.view(1, 1, k, 1) - d
    cols = x.view(1, w, 1, 1) + s.view(1, 1, 1, k) - d
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    window = torch.where(inside, rows * w + cols, h * w).reshape(1, h * w, k * k)
    products = torch.bmm(f1.flatten(2).transpose(1, 2), F.pad(f2.flatten(2), (0, zeros)))
    gathered = products.gather(2, window.expand(b, -1, -1)) / c
    return gathered.transpose(1, 2).reshape(b, k * k, h, w)


def _row_bands(f1: torch.Tensor, f2: torch.Tensor, d: int) -> torch.Tensor:
    """:func:`correlation` from 2d+1 products per row: row y of f1 against row y + i - d of f2.

    f2 is padded with d zero rows above and below and zero columns to the right, which a
    displacement outside it reads. Each row offset's (H, W, W + z) product is gathered before
    the next is computed: 1.8 MB per sample at the paper preset, against 92 MB for
    :func:`_all_pairs`.
    """
    b, c, h, w = f1.shape
    k, zeros = 2 * d + 1, _zeros(w)
    a = f1.permute(0, 2, 3, 1).contiguous()  # (B, H, W, C)
    padded = F.pad(f2, (0, zeros, d, d)).permute(0, 2, 1, 3).contiguous()  # (B, H+2d, C, W+z)
    cols = torch.arange(w, device=f1.device).view(w, 1) + torch.arange(k, device=f1.device) - d
    window = torch.where((cols >= 0) & (cols < w), cols, w).expand(b, h, w, k)
    bands = [(a @ padded[:, i : i + h]).gather(3, window) for i in range(k)]  # (B, H, W, k) each
    return torch.stack(bands, 3).reshape(b, h, w, k * k).permute(0, 3, 1, 2) / c


def _to_input(images: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 → (B, 3, H, W) float around zero."""
    return images.permute(0, 3, 1, 2).float().div(255.0).sub(0.5)


class _Head(nn.Module):
    """Strided convolutions from the 1/8 map down to 1/32, flattened, then the two FC layers."""

    def __init__(
        self,
        cin: int,
        c: int,
        fc: int,
        outputs: int,
        size: tuple[int, int],
        pool: list[int] | None = None,
    ) -> None:
        super().__init__()
        layers = [
            _conv(cin, 4 * c, 3),
            _conv(4 * c, 8 * c, 3, 2),
            _conv(8 * c, 8 * c, 3),
            _conv(8 * c, 8 * c, 3, 2),
            _conv(8 * c, 8 * c, 3),
        ]
        if pool is not None:
            layers.append(nn.AdaptiveAvgPool2d(tuple(pool)))
        self.convs = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, cin, *size)).numel()
        self.fc = nn.Sequential(
            nn.Linear(flat, fc),
            nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(fc, fc),
            nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(fc, outputs),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(x).flatten(1))


def _tower(c: int) -> nn.Sequential:
    """FlowNet's first three layers: to 1/8 resolution with 4c channels."""
    return nn.Sequential(_conv(3, c, 7, 2), _conv(c, 2 * c, 5, 2), _conv(2 * c, 4 * c, 5, 2))


def _eighth(config: NetworkConfig) -> tuple[int, int]:
    h, w = config.height, config.width
    for _ in range(3):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w


class ApproachNet(nn.Module):
    """CNN_approach: (current, goal) images → Δx from current to goal, in label_scale units."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        if config.task != "approach":
            raise ValueError(f"ApproachNet needs an approach config, got {config.task!r}")
        self.config = config
        c, d = config.channels, config.max_displacement
        self.tower = _tower(c)
        self.redirect = _conv(4 * c, c, 1)
        self.head = _Head((2 * d + 1) ** 2 + c, c, config.fc, 6, _eighth(config), config.pool)
        scale = config.label_scale or [1.0] * 6
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32))

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """The tower's (B, 4c, H/8, W/8) features of a (B, H, W, 3) uint8 batch.

        Apart from :meth:`compare` because a servo session's goal image never changes: its
        features are computed once (:class:`SessionApproach`).
        """
        return self.tower(_to_input(images))

    def compare(self, f1: torch.Tensor, f2: torch.Tensor) -> torch.Tensor:
        """Normalised Δx from the image whose features are ``f1`` to that of ``f2``."""
        corr = F.leaky_relu(correlation(f1, f2, self.config.max_displacement), 0.1)
        return self.head(torch.cat([corr, self.redirect(f1)], 1))

    def to_goal(self, image: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Normalised Δx from a (1, H, W, 3) uint8 image to the goal whose features are ``goal``.

        :meth:`encode` and :meth:`compare` in one method, so that a servo step is one call of
        the runtime: handing the features from one exported graph to the next would add a copy
        between two ONNX Runtime sessions to every step.
        """
        return self.compare(self.encode(image), goal)

    def both_ways(self, image: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(image → goal, goal → image) normalised Δx, shape (2, 6), as one call (:meth:`to_goal`).

        The two comparisons run as a batch of two through the correlation and the head.
        """
        f = self.encode(image)
        return self.compare(torch.cat([f, goal]), torch.cat([goal, f]))

    def forward(self, image_1: torch.Tensor, image_2: torch.Tensor) -> torch.Tensor:
        """Normalised Δx of two (B, H, W, 3) uint8 batches."""
        f1, f2 = self.encode(torch.cat([image_1, image_2])).chunk(2)
        return self.compare(f1, f2)

    def predict(self, image_1: torch.Tensor, image_2: torch.Tensor) -> torch.Tensor:
        """Δx [m, rad]."""
        return self.forward(image_1, image_2) * self.scale


class AvoidNet(nn.Module):
    """CNN_avoid: current image → 180 collision-safety values G_n in [0, 1]."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        if config.task != "avoid":
            raise ValueError(f"AvoidNet needs an avoid config, got {config.task!r}")
        self.config = config
        c = config.channels
        self.tower = _tower(c)
        self.head = _Head(4 * c, c, config.fc, config.outputs, _eighth(config), config.pool)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Logits of G_n for a (B, H, W, 3) uint8 batch."""
        return self.head(self.tower(_to_input(image)))

    def predict(self, image: torch.Tensor) -> torch.Tensor:
        """G_n in [0, 1]."""
        return torch.sigmoid(self.forward(image))


def _inference_copy(net: ApproachNet | AvoidNet) -> ApproachNet | AvoidNet:
    """An eval-mode copy of ``net`` to export (the caller's stays as it is)."""
    return copy.deepcopy(net).eval()


def session_avoid(net: AvoidNet, device: str = "cpu") -> Callable[[torch.Tensor], torch.Tensor]:
    """CNN_avoid's ``predict`` at batch 1, run by the servo's runtime (:mod:`control.runtime`).

    The same outputs as eager to 1e-6.
    """
    c = net.config
    image = torch.zeros(1, c.height, c.width, 3, dtype=torch.uint8)
    return prepared(_inference_copy(net), "predict", image, device=device)


class SessionApproach:
    """A CNN_approach prepared for one servo session: the goal's features are computed once.

    Each frame then costs one tower pass (the current image), not two. Read both ways, the
    current and the goal features go through the correlation and the head as a batch of two:
    (current → goal, goal → current), whose errors are partly independent (the learned
    policy's fine step averages them, control/policies/learned.py). Each reading is one call of the
    servo's runtime (:meth:`ApproachNet.to_goal`, :meth:`ApproachNet.both_ways`), as
    :func:`session_avoid`.

    Args:
        net: a trained CNN_approach.
        device: where it runs (:func:`control.runtime.prepared`).
        readings: the readings to prepare, of ``one_way`` and ``both_ways``: each is an export
            on a machine's first run and a runtime session in memory, and the learned policy's
            coarse network reads one way only, its fine network both ways only.
    """

    def __init__(
        self,
        net: ApproachNet,
        device: str = "cpu",
        readings: tuple[str, ...] = ("one_way", "both_ways"),
    ) -> None:
        c, net = net.config, _inference_copy(net)
        image = torch.zeros(1, c.height, c.width, 3, dtype=torch.uint8)
        with torch.inference_mode():
            f = net.encode(image)
        self._encode = prepared(net, "encode", image, device=device)
        methods = {"one_way": "to_goal", "both_ways": "both_ways"}
        self._readings = {r: prepared(net, methods[r], image, f, device=device) for r in readings}
        self._scale = net.scale.detach().cpu().clone()
        self._goal: torch.Tensor | None = None

    @torch.inference_mode()
    def set_goal(self, goal: torch.Tensor) -> None:
        """Encode the goal image, a (1, H, W, 3) uint8 batch."""
        self._goal = self._encode(goal)

    @torch.inference_mode()
    def one_way(self, current: torch.Tensor) -> torch.Tensor:
        """Δx from the current image (a batch of one) to the goal [m, rad], shape (6,)."""
        return self._read("one_way", current)[0]

    @torch.inference_mode()
    def both_ways(self, current: torch.Tensor) -> torch.Tensor:
        """(Δx current → goal, Δx goal → current) [m, rad], shape (2, 6)."""
        return self._read("both_ways", current)

    def _read(self, reading: str, current: torch.Tensor) -> torch.Tensor:
        if reading not in self._readings:
            raise RuntimeError(f"SessionApproach: {reading} was not among the readings prepared")
        if self._goal is None:
            raise RuntimeError("SessionApproach: set_goal before reading an image")
        return self._readings[reading](current, self._goal) * self._scale


def build_network(config: NetworkConfig) -> ApproachNet | AvoidNet:
    """The network a config describes."""
    return ApproachNet(config) if config.task == "approach" else AvoidNet(config)
