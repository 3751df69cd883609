"""``control evaluate``: the evaluation protocol, reported like the paper's Table 1.

Each session draws a random scene (§6.2 target, 0–3 obstacles as in §6.3) and a reachable,
collision-free Range 1 start that sees the target, then servos the mock driver's joint-level
arm in process until convergence or the step limit. Errors are the final camera pose against
the goal: Δx, Δy, Δz [mm] and Δφ, Δθ, Δψ [deg] in WAIST axes; like Table 1, the norms are
taken of the per-axis mean absolute errors.

``--task pick`` runs the whole pick of each session's scene from HIRO's home pose (approach,
servo, grasp) and judges the grasp in a physics world whose objects differ from the twin's
by a perception error: each object moved ``mm`` in a random horizontal direction, turned by
``deg`` either way, and each extent off by up to ``mm``. The servo sees only the twin, so the
grasp meets the world as a real cell's would.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from drivers.base import Driver
from drivers.bus import BusConfig
from drivers.client import BusDriver
from drivers.limits import LARM_HOME
from drivers.mock import MockDriver
from perception import Scene, SceneObject
from perception.geometry import yaw_quaternion
from twin.camera import project
from twin.errors import TwinError
from twin.goal import target_reference
from twin.kinematics import ArmKinematics
from twin.random_scene import random_scene
from twin.world import World

from .config import ServoConfig
from .embedded import embedded_mock, free_loopback_endpoint
from .pick import PickStatus, run_pick
from .policies import OraclePolicy
from .policies.base import Policy
from .servo import ServoLoop, ServoStatus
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


def _draw(
    rng: np.random.Generator,
    config: ServoConfig,
    make_policy: Callable[[np.ndarray], Policy],
    start: np.random.Generator | None,
) -> tuple[World, ArmKinematics, np.ndarray, ServoLoop] | None:
    """A protocol scene and its session (a start drawn from ``start``, None: Range 1's centre)."""
    world = World(random_scene(rng))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    try:
        q0, loop = prepare_session(world, kin, make_policy, config, start)
    except TwinError:
        return None
    return world, kin, q0, loop


def _servo_row(index: int, world: World, loop: ServoLoop, result, config: ServoConfig) -> dict:
    """The Table 1 fields of a session: the servo's end against its goal (NaN if it never ran)."""
    ticks = result.ticks if result is not None else []
    errors = [*ticks[-1].error_mm, *ticks[-1].error_deg] if ticks else [float("nan")] * 6
    compute = [t.render_ms + t.policy_ms + t.qp_ms + t.io_ms for t in ticks]
    fov, limits = _violations(world, loop, [t.q for t in ticks])
    return {
        "session": index,
        "status": result.status if result is not None else "not-run",
        "reason": result.reason if result is not None else "",
        "obstacles": len(world.scene.objects) - 1,
        "target": world.scene.target.kind,
        **dict(zip(AXES, errors, strict=True)),
        "iterations": len(ticks),
        "ms_per_iteration": float(np.median(compute)) if compute else float("nan"),
        "motion_ms": len(ticks) * config.period * 1000,
        "collision": result is not None and result.status == ServoStatus.contact,
        "fov_violations": fov,
        "joint_limit_violations": limits,
    }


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
        if (drawn := _draw(rng, config, make_policy, rng)) is None:
            continue
        world, _, q0, loop = drawn
        try:
            with _arm(q0, over_zenoh) as arm:
                result = loop.run(arm)
            return _servo_row(index, world, loop, result, config)
        except TwinError:
            continue
        finally:
            loop.close()
    raise TwinError(f"session {index}: no usable scene and start in 20 draws")


def _perturb_object(o: SceneObject, rng: np.random.Generator, mm: float, deg: float) -> dict:
    d = o.model_dump(exclude_none=True)
    a = rng.uniform(-np.pi, np.pi)
    d["position"] = [o.position[0] + mm / 1000 * np.cos(a), o.position[1] + mm / 1000 * np.sin(a)]
    turn = np.radians(deg) * rng.choice((-1.0, 1.0))
    d["quaternion"] = yaw_quaternion(o.yaw + turn)  # a turn about the vertical
    grow = lambda v: max(0.005, v + rng.uniform(-mm, mm) / 1000)  # noqa: E731
    if o.kind == "box":
        d["size"] = [grow(v) for v in o.size]
        height = d["size"][2]
    else:
        d["radius"], d["height"] = grow(2 * o.radius) / 2, grow(o.height)
        height = d["height"]
    d["position"].append(o.position[2] - o.extents[2] / 2 + height / 2)  # still on the table
    return d


def perturbed(scene: Scene, rng: np.random.Generator, mm: float, deg: float) -> Scene:
    """A physically valid scene whose objects differ from ``scene``'s by a perception error.

    Raises:
        TwinError: no valid perturbation in 20 draws (objects too close to move that far).
    """
    if mm == 0 and deg == 0:
        return scene
    for _ in range(20):
        objects = [_perturb_object(o, rng, mm, deg) for o in scene.objects]
        truth = scene.model_copy(update={"objects": [SceneObject(**o) for o in objects]})
        try:
            World(truth)
        except TwinError:
            continue
        return truth
    raise TwinError(f"no valid scene within {mm} mm / {deg} deg of the twin's in 20 draws")


def run_pick_session(
    index: int,
    seed: int,
    config: ServoConfig,
    make_policy: Callable[[np.ndarray], Policy],
    error: tuple[float, float] = (0.0, 0.0),
) -> dict:
    """One pick from HIRO's home pose, judged in a world off by ``error`` (mm, deg)."""
    rng = np.random.default_rng([seed, index])
    for _ in range(20):
        if (drawn := _draw(rng, config, make_policy, None)) is None:
            continue
        world, kin, q0, loop = drawn
        try:
            truth = perturbed(world.scene, np.random.default_rng([seed, index, 1]), *error)
            with MockDriver(LARM_HOME) as arm:
                pick = run_pick(world, kin, loop, q0, arm, config, truth=truth)
        except TwinError:
            continue
        finally:
            loop.close()
        row = _servo_row(index, world, loop, pick.servo, config)
        return row | {
            "status": row["status"] if pick.servo is not None else pick.status,
            "pick_status": pick.status,
            "reason": pick.reason,
            "collision": row["collision"] or bool(pick.verdict and pick.verdict.collisions),
            "approach_collision": pick.status == PickStatus.approach_contact,
            "grasped": pick.status == PickStatus.grasped,
            "pick_seconds": pick.robot_seconds,
            # the mock in process moves at once: the wall time is what the arm waits for
            "compute_seconds": pick.wall_seconds,
        }
    raise TwinError(f"session {index}: no usable scene and start in 20 draws")


def summarise(rows: list[dict]) -> dict:
    """Table 1's statistics and the counts."""
    err = np.abs(np.array([[r[a] for a in AXES] for r in rows]))
    mean, std = err.mean(axis=0), err.std(axis=0)
    return {
        "sessions": len(rows),
        "converged": sum(r["status"] == ServoStatus.converged for r in rows),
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
    task: str = "servo",
    error: tuple[float, float] = (0.0, 0.0),
) -> dict:
    """Run the protocol; returns ``{"per_session": [...], "summary": {...}}``.

    Sessions draw the same scenes and starts whatever the policy, so policies compare alike.
    ``task`` "pick" runs :func:`run_pick_session` with the perception ``error`` (mm, deg).
    """
    rows = []
    for i in range(sessions):
        if task == "pick":
            rows.append(run_pick_session(i, seed, config, make_policy, error))
        else:
            rows.append(run_session(i, seed, config, make_policy, over_zenoh))
        if on_session is not None:
            on_session(rows[-1])
    summary = summarise(rows)
    if task == "pick":
        summary |= {
            "grasped": sum(r["grasped"] for r in rows),
            "approach_collisions": sum(r["approach_collision"] for r in rows),
            "pick_seconds_median": float(np.median([r["pick_seconds"] for r in rows])),
            "compute_seconds_median": float(np.median([r["compute_seconds"] for r in rows])),
            "perception_error": list(error),
        }
    return {"per_session": rows, "summary": summary}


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
        f"{summary['iterations_median']:g} (paper ~40), compute "
        f"{summary['ms_per_iteration_median']:.1f} ms/iteration (paper "
        f"{PAPER['ms_per_iteration']:.0f} ms), motion {summary['motion_ms_median']:.0f} ms"
    )
    return "\n".join([head, ours_m, ours_s, pap_m, pap_s, defi, counts])
