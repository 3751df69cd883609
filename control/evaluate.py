"""``control evaluate``: the protocol of DESIGN.md §5, reported like the paper's Table 1.

Each session draws a random scene (§6.2 target, 0–3 obstacles as in §6.3) and a reachable,
collision-free Range 1 start that sees the target, then servos the mock driver's joint-level
arm in process until convergence or the step limit. Errors are the final camera pose against
the goal: Δx, Δy, Δz [mm] and Δφ, Δθ, Δψ [deg] in WAIST axes; like Table 1, the norms are
taken of the per-axis mean absolute errors.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from drivers.base import Driver
from drivers.bus import BusConfig
from drivers.client import BusDriver
from drivers.mock import MockDriver
from twin.camera import project
from twin.errors import TwinError
from twin.goal import target_reference
from twin.kinematics import ArmKinematics
from twin.random_scene import random_scene
from twin.world import World

from .config import ServoConfig
from .embedded import embedded_mock, free_loopback_endpoint
from .policy import OraclePolicy, Policy
from .servo import ServoLoop
from .session import prepare_session

PAPER = {
    "mean": [1.72, 3.21, 2.61, 1.42, 0.72, 0.33],
    "std": [1.35, 4.62, 2.25, 2.14, 0.55, 0.50],
    "position_mm": 4.5,
    "orientation_deg": 1.6,
    "ms_per_iteration": 1200.0,
}
DEFINET = {"position_mm": 12.4, "orientation_deg": 3.8}
AXES = ("dx_mm", "dy_mm", "dz_mm", "dphi_deg", "dtheta_deg", "dpsi_deg")


def _violations(world: World, loop: ServoLoop, qs: list) -> tuple[int, int]:
    """Ticks with the target outside the image, and with a joint outside its limits."""
    ref = target_reference(world)
    k = loop.camera.intrinsics
    fov = limits = 0
    for q in qs:
        q = np.asarray(q)
        limits += int(np.any(q < loop.kin.lower - 1e-9) or np.any(q > loop.kin.upper + 1e-9))
        world.set_arm(q)
        u, v, z = project(ref, world.camera_pose(), k)[0]
        fov += int(not (z > 0 and 0 <= u < k.width and 0 <= v < k.height))
    return fov, limits


@contextmanager
def _arm(q0: np.ndarray, over_zenoh: bool) -> Iterator[Driver]:
    """The mock arm in process, or served on a loopback port and driven over zenoh."""
    if not over_zenoh:
        with MockDriver(q0) as arm:
            yield arm
        return
    bus = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(q0, bus), BusDriver(bus) as arm:
        yield arm


def run_session(
    index: int,
    seed: int,
    config: ServoConfig,
    make_policy: Callable[[np.ndarray], Policy],
    over_zenoh: bool = False,
) -> dict:
    """One session; scenes and starts that cannot be used are redrawn from the same stream."""
    rng = np.random.default_rng([seed, index])
    for _ in range(20):
        world = World(random_scene(rng))
        kin = ArmKinematics(locked=world.data.qpos.copy())
        try:
            q0, loop = prepare_session(world, kin, make_policy, config, rng)
        except TwinError:
            continue
        try:
            with _arm(q0, over_zenoh) as arm:
                result = loop.run(arm)
            fov, limits = _violations(world, loop, [t.q for t in result.ticks])
        except TwinError:
            continue
        finally:
            loop.close()
        last = result.ticks[-1]
        compute = [t.render_ms + t.policy_ms + t.qp_ms + t.io_ms for t in result.ticks]
        return {
            "session": index,
            "status": result.status,
            "reason": result.reason,
            "obstacles": len(world.scene.objects) - 1,
            "target": world.scene.target.kind,
            **dict(zip(AXES, [*last.error_mm, *last.error_deg], strict=True)),
            "iterations": len(result.ticks),
            "ms_per_iteration": float(np.median(compute)),
            "motion_ms": len(result.ticks) * config.period * 1000,
            "collision": result.status == "contact",
            "fov_violations": fov,
            "joint_limit_violations": limits,
        }
    raise TwinError(f"session {index}: no usable scene and start in 20 draws")


def summarise(rows: list[dict]) -> dict:
    """Table 1's statistics and the counts."""
    err = np.abs(np.array([[r[a] for a in AXES] for r in rows]))
    mean, std = err.mean(axis=0), err.std(axis=0)
    return {
        "sessions": len(rows),
        "converged": sum(r["status"] == "converged" for r in rows),
        "mean": dict(zip(AXES, mean.tolist(), strict=True)),
        "std": dict(zip(AXES, std.tolist(), strict=True)),
        "position_error_mm": float(np.linalg.norm(mean[:3])),
        "orientation_error_deg": float(np.linalg.norm(mean[3:])),
        "collisions": sum(r["collision"] for r in rows),
        "fov_violations": sum(r["fov_violations"] for r in rows),
        "joint_limit_violations": sum(r["joint_limit_violations"] for r in rows),
        "iterations_median": float(np.median([r["iterations"] for r in rows])),
        "ms_per_iteration_median": float(np.median([r["ms_per_iteration"] for r in rows])),
        "motion_ms_median": float(np.median([r["motion_ms"] for r in rows])),
    }


def evaluate(
    sessions: int,
    seed: int,
    config: ServoConfig,
    on_session: Callable[[dict], None] | None = None,
    make_policy: Callable[[np.ndarray], Policy] = OraclePolicy,
    over_zenoh: bool = False,
) -> dict:
    """Run the protocol; returns ``{"per_session": [...], "summary": {...}}``.

    Sessions draw the same scenes and starts whatever the policy, so policies compare alike.
    """
    rows = []
    for i in range(sessions):
        rows.append(run_session(i, seed, config, make_policy, over_zenoh))
        if on_session is not None:
            on_session(rows[-1])
    return {"per_session": rows, "summary": summarise(rows)}


def table(summary: dict, policy: str) -> str:
    """Table 1 beside the paper's and DEFINet's figures."""
    m, s = summary["mean"], summary["std"]
    head = f"{'':>18}" + "".join(f"{a:>11}" for a in AXES) + f"{'pos norm':>10}{'rot norm':>10}"
    ours_m = f"{policy + ' mean':>18}" + "".join(f"{m[a]:11.3f}" for a in AXES)
    ours_m += f"{summary['position_error_mm']:10.3f}{summary['orientation_error_deg']:10.3f}"
    ours_s = f"{policy + ' std':>18}" + "".join(f"{s[a]:11.3f}" for a in AXES)
    pap_m = f"{'paper mean':>18}" + "".join(f"{v:11.2f}" for v in PAPER["mean"])
    pap_m += f"{PAPER['position_mm']:10.1f}{PAPER['orientation_deg']:10.1f}"
    pap_s = f"{'paper std':>18}" + "".join(f"{v:11.2f}" for v in PAPER["std"])
    defi = f"{'DEFINet':>18}" + " " * 66 + f"{DEFINET['position_mm']:10.1f}"
    defi += f"{DEFINET['orientation_deg']:10.1f}"
    counts = (
        f"converged {summary['converged']}/{summary['sessions']}, collisions "
        f"{summary['collisions']}, field-of-view violations {summary['fov_violations']}, "
        f"joint-limit violations {summary['joint_limit_violations']}, iterations median "
        f"{summary['iterations_median']:.0f} (paper ~40), compute "
        f"{summary['ms_per_iteration_median']:.1f} ms/iteration (paper "
        f"{PAPER['ms_per_iteration']:.0f} ms), motion {summary['motion_ms_median']:.0f} ms"
    )
    return "\n".join([head, ours_m, ours_s, pap_m, pap_s, defi, counts])
