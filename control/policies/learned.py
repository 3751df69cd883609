"""The learned policy: CNN_approach's Δx and CNN_avoid's G from the wrist images (paper §4)."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from twin.pose import invert_difference
from twin.world import World

from ..checkpoint import SHIPPED, has_network, load_network, to_batch
from ..networks import ApproachNet, AvoidNet, SessionApproach, session_avoid
from .base import PolicyOutput

#: The fine CNN_approach takes over when the coarse one predicts less than this from the goal
#: (per axis, [m] and [rad]) and keeps the hand until its own prediction exceeds FINE_KEEP:
#: it was trained on Range 2b, within 10 mm and 5° of the goal (twin dataset --set fine).
FINE_ENTER = (0.008, np.radians(4.0))
FINE_KEEP = (0.010, np.radians(5.0))


def _within(dx: np.ndarray, bound: tuple[float, float], yaw: bool) -> bool:
    """Whether Δx lies inside ``bound`` (per axis), ψ counted only when ``yaw``."""
    angles = dx[3:] if yaw else dx[3:5]
    return bool(np.abs(dx[:3]).max() <= bound[0] and np.abs(angles).max() <= bound[1])


class LearnedPolicy:
    """CNN_approach's Δx from the current to the goal image, and CNN_avoid's G (paper §4).

    The networks see the images the loop renders, so their input size must match the
    servo config's (:func:`policy_factory` checks it). With a ``fine``
    CNN_approach, the coarse one brings the hand near the goal and the fine one, trained on
    Range 2b alone, takes the last steps (FINE_ENTER, FINE_KEEP), reading each pair both ways:
    one network still runs per step, two on the step that hands over. Each network encodes
    the goal image once per session (:class:`control.networks.SessionApproach`).

    In a scene with obstacles the loop asks for G in most steps (eq. 2 applies whenever the
    hand could reach one), so CNN_avoid starts on a worker thread as soon as the image is
    there and runs on the second core while CNN_approach runs on the first (ONNX Runtime
    releases the GIL); a reading the loop does not ask for is dropped. Each network still
    runs on one thread, so G is the same as read in turn.

    Args:
        approach: a trained :class:`control.networks.ApproachNet`.
        avoid: a trained :class:`control.networks.AvoidNet`.
        fine: an ApproachNet fine-tuned near the goal, or None.
        threads: torch's CPU threads.
        device: where the networks run: ``cpu`` (ONNX Runtime) or a torch device such as
            ``cuda`` (eager PyTorch there; :func:`control.runtime.prepared`).
    """

    name = "learned"

    def __init__(
        self,
        approach: ApproachNet,
        avoid: AvoidNet,
        fine: ApproachNet | None = None,
        threads: int = 1,
        device: str = "cpu",
    ) -> None:
        self.approach, self.avoid = approach.eval(), avoid.eval()
        # One thread: the loop shares the cores with the renderer and the bus, and torch's
        # thread pool, oversubscribed, stalled iterations to 0.6 s (bench/networks.py).
        torch.set_num_threads(threads)
        self._approach = SessionApproach(approach, device, ("one_way",))
        self._avoid = session_avoid(avoid, device)
        self._fine = None if fine is None else SessionApproach(fine.eval(), device, ("both_ways",))
        self._goal: np.ndarray | None = None  # the image the networks encoded
        self._near = False  # the fine network has the hand
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="cnn-avoid")
        self._ahead: Future | None = None  # the last step's CNN_avoid on the worker

    @classmethod
    def load(cls, folder: Path = SHIPPED, device: str = "cpu") -> LearnedPolicy:
        """The networks saved in ``folder`` (default: the shipped cpu model), run on ``device``."""
        fine = (
            load_network(folder, "approach", "approach_fine")
            if has_network(folder, "approach_fine")
            else None
        )
        approach, avoid = load_network(folder, "approach"), load_network(folder, "avoid")
        return cls(approach, avoid, fine, device=device)

    @property
    def stage(self) -> str:
        """Which CNN_approach made the last prediction: coarse or fine."""
        return "fine" if self._near else "coarse"

    def _fine_delta(self, x: torch.Tensor, yaw: bool) -> np.ndarray | None:
        """The fine network's Δx read both ways, or None when either reading leaves its range.

        The mean of Δx(current → goal) and the inverse of Δx(goal → current): both see the
        same two images, through the correlation in opposite order, so their errors are
        partly independent; on held-out Range 2b pairs the mean ψ error falls from 0.57° (one
        way) to 0.47° (bench/networks.py, ``fine 2x``).
        """
        readings = self._fine.both_ways(x).double().numpy()
        forward, backward = readings[0], invert_difference(readings[1])[0]
        if _within(forward, FINE_KEEP, yaw) and _within(backward, FINE_KEEP, yaw):
            return (forward + backward) / 2
        return None

    def _delta(self, x: torch.Tensor, yaw: bool) -> np.ndarray:
        """Δx from the network whose range the hand is in; the fine one must agree it is."""
        if self._fine is not None and self._near:
            fine = self._fine_delta(x, yaw)
            if fine is not None:
                return fine
            self._near = False
            return self._approach.one_way(x).double().numpy()
        dx = self._approach.one_way(x).double().numpy()
        if self._fine is not None and _within(dx, FINE_ENTER, yaw):
            fine = self._fine_delta(x, yaw)
            if fine is not None:
                self._near = True
                return fine
        return dx

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) the networks were trained on [px]."""
        return self.approach.config.width, self.approach.config.height

    def act(self, current: np.ndarray, goal: np.ndarray, world: World) -> PolicyOutput:
        """v_g = CNN_approach(current, goal); G = CNN_avoid(current).

        Only the target's kind is read from the twin: a cylinder's red cross looks the same
        every 90°, so the network's ψ for it is noise, and any closing direction fits a
        cylinder; ψ is dropped for cylinders (their goal keeps the start's yaw), and the
        hand-over to the fine network does not wait on it.
        """
        if self._goal is not goal:
            goal_batch = to_batch(goal)
            for net in (self._approach, self._fine):
                if net is not None:
                    net.set_goal(goal_batch)
            self._goal = goal
            self._near = False  # a new session starts with the coarse network
        x = to_batch(current)
        ahead = self._avoid_ahead(x, world)
        yaw = world.scene.target.kind != "cylinder"
        with torch.inference_mode():
            v_g = self._delta(x, yaw)
        if not yaw:
            v_g[5] = 0.0
        return PolicyOutput(v_g, ahead.result if ahead is not None else lambda: self._safety(x))

    def _safety(self, x: torch.Tensor) -> np.ndarray:
        with torch.inference_mode():  # per thread: the worker enters it too
            return self._avoid(x)[0].double().numpy()

    def _avoid_ahead(self, x: torch.Tensor, world: World) -> Future | None:
        """CNN_avoid of ``x`` started on the worker when the scene has an obstacle, else None.

        The last step's reading has finished by now (it ran beside a whole CNN_approach); it
        is waited for, so that an error of one the loop did not ask for still surfaces.
        """
        if self._ahead is not None:
            self._ahead.result()
            self._ahead = None
        if any(o.role == "obstacle" for o in world.scene.objects):
            # its own copy: the loop may render the next frame into a buffer it reuses
            self._ahead = self._worker.submit(self._safety, x.clone())
        return self._ahead
