"""The cell's robot behind the driver interface: what ``cell serve`` puts on the bus.

The arm tracks its position targets as the mock's does (a first-order lag under the velocity
caps, :class:`drivers.mock.MockDriver`), and the world's physics moves it there one step at a
time, so what it touches is pushed. The hand is the world's: the width command becomes a
proximal angle for force-limited servos, and the finger joints it reports are where the
fingers stopped, on an object or at their stop, as HIRO reports them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.base import LocalDriver
from drivers.hand import HandCommand, proximal_angle, validate_hand
from drivers.limits import LARM_HOME, LARM_LIMITS
from drivers.mock import MockDriver

from .world import Cell, WorldSpec


class CellDriver(LocalDriver):
    """HIRO's left arm and hand in the simulated cell.

    Args:
        world: what stands on the table.
        initial: the arm's starting joints [rad] (HIRO's home pose).
    """

    kind = "sim"

    def __init__(self, world: WorldSpec, initial: Sequence[float] = LARM_HOME) -> None:
        super().__init__(LARM_LIMITS)
        self.cell = Cell(world)
        self._arm = MockDriver(initial, rate_hz=1.0 / self.cell.model.opt.timestep)
        self._arm.connect()
        self.hand_command = validate_hand(0.100, 100.0)
        self.cell.command_fingers(proximal_angle(self.hand_command.width), 100.0)
        self._settle(np.asarray(initial, float))
        self._start = {o.id: self.cell.pose(o.id) for o in world.objects}
        #: Each hand command as the world saw it: when, the width and effort, where the wrist
        #: camera and the target were.
        self.hand_log: list[dict] = []

    def _settle(self, q: np.ndarray, seconds: float = 0.3) -> None:
        """Let the objects come to rest on the table with the arm at ``q``."""
        for _ in range(round(seconds / self.cell.model.opt.timestep)):
            self.cell.step(q)

    def read_state(self) -> np.ndarray:
        """The arm's joints [rad], as the world has them."""
        self.require_connected()
        return self.cell.arm_q

    def _clamp_origin(self) -> np.ndarray:
        return self.cell.arm_q

    def _execute(self, position: tuple[float, ...], dt: float) -> int:
        self._arm.send_command(self.joint_names, position, dt)
        return self._number()

    def send_hand(self, width: float, effort: float) -> HandCommand:
        """Drive the fingers towards ``width`` [m] with ``effort`` [%] of their torque."""
        self.require_connected()
        self.hand_command = validate_hand(width, effort)
        self.cell.command_fingers(proximal_angle(width), effort)
        self.hand_log.append(
            {
                "time_s": self.cell.time,
                "width": width,
                "effort": effort,
                "wrist_cam": self.cell.site_pose("wrist_cam").tolist(),
                "target": self.cell.pose("target").tolist() if "target" in self._start else None,
            }
        )
        return self.hand_command

    def read_hand(self) -> np.ndarray:
        """The four finger joints [rad] where the fingers are."""
        self.require_connected()
        return self.cell.fingers

    def hold(self) -> None:
        """Stop where the arm is."""
        self.require_connected()
        self._arm.hold()

    def advance(self, duration: float) -> None:
        """Run the world for ``duration`` seconds, the arm tracking its target."""
        dt = self.cell.model.opt.timestep
        for _ in range(max(1, round(duration / dt))):
            self._arm.advance(dt)
            self.cell.step(self._arm.position)

    def truth(self) -> dict:
        """The world's truth: each object's shape, start and pose now, its rise, the collisions.

        Poses are [m, w x y z], extents [m], the rise [mm]; collisions are the robot's contacts
        with the table or an object other than the target, and the target's with other
        objects; ``hand_commands`` is :attr:`hand_log`.
        """
        out = {}
        specs = {o.id: o for o in self.cell.spec.objects}
        for oid, start in self._start.items():
            now = self.cell.pose(oid)
            out[oid] = {
                "shape": specs[oid].shape,
                "extents": list(specs[oid].extents()),
                "start": start.tolist(),
                "now": now.tolist(),
                "rose_mm": float((now[2] - start[2]) * 1000),
            }
        hits = self.cell.collisions
        return {
            "time_s": self.cell.time,
            "objects": out,
            "collisions": {
                "steps": len(hits),
                "worst_mm": max((h[2] for h in hits), default=0.0) * 1000,
                "pairs": sorted({f"{robot} on {other}" for robot, other, _ in hits}),
            },
            "hand_commands": self.hand_log,
        }
