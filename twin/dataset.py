"""Training data for CNN_approach and CNN_avoid, generated in the twin (paper §6.2-6.3).

Sets (``--set``):

- ``A``: the Fig. 5 cuboid (50 x 100 x 40 mm, the repository's ``target_only`` fixture) at a
  random table position and yaw; pairs Range 1 → Range 1 and Range 2a → Range 2b.
- ``B``: a random cuboid or cylinder (:mod:`twin.random_scene`); pairs drawn from x, y ±30 mm,
  z ±20 mm, φ, θ ±5°, ψ ±10° around the 80 mm reference, and Range 2b → Range 2b.
- ``C``: as B with 1-3 obstacles on the table.
- ``heldout``: random shapes, 0-3 obstacles, one third each of Range 1 → Range 1, Range 2a →
  Range 2b and Range 2b → Range 2b: the benchmark's test pairs, never trained on.
- ``fine``: random shapes, 0-3 obstacles; pairs Range 2b → Range 2b and Range 2b → the goal
  pose itself (what the servo loop's last steps see): data for the fine CNN_approach that
  takes over near the goal (:mod:`control.policies.learned`).
- ``avoid``: a random target and 0-3 obstacles whose centres lie 70-120 mm horizontally from the
  hand; the label is eq. (1)'s 180 values at the hand (:func:`twin.avoid.hand_safety`).

Every pose is reached by IK within the joint limits, with no contact between the robot and the
table or an object, and with the target's reference point (the centre of its red cross) inside
the image with a 5 % margin. Rotations are applied to the goal orientation (camera looking down,
x across the target's short side). Labels of pairs are Δx of :mod:`twin.pose`.

Shards are independent: shard i draws from a generator seeded by (seed, set, i), so the result
does not depend on the number of workers or on how often a run was interrupted.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from perception import Scene, scene_from_dict
from perception.geometry import yaw_quaternion

from .avoid import hand_safety, world_elements
from .camera import CameraRenderer, intrinsics, project
from .errors import SceneRejected, UnreachableError
from .goal import goal_pose, target_reference
from .ik import solve_ik
from .kinematics import ArmKinematics
from .pose import pose_difference
from .random_scene import TABLE, TARGET_AREA, random_scene
from .ranges import (
    RANGE_1,
    RANGE_2A,
    RANGE_2B,
    RANGE_AVOID,
    RANGE_B,
    RANGE_GOAL,
    PoseRange,
    sample_pose,
)
from .robot import CAMERA_NAME
from .shards import (
    IDENTITY,
    DatasetError,
    Folder,
    has_manifest,
    read_manifest,
    shard_length,
    write_manifest,
    write_shard,
)
from .world import World

#: The Fig. 5 cuboid [m]: the size of the repository's target_only fixture.
FIG5_CUBOID = (0.05, 0.10, 0.04)
#: Fraction of the image kept clear around the target's reference point.
VIEW_MARGIN = 0.05
#: Pairs drawn in one scene before the next (a new scene costs a renderer, ~0.1 s).
PAIRS_PER_SCENE = 25
#: Hand poses per CNN_avoid scene (all within 5 mm of the point the obstacles surround).
POSES_PER_AVOID_SCENE = 10
VERSION = 1


class PairKind(NamedTuple):
    """Where Image 1 and Image 2 of a pair are drawn from."""

    name: str
    start: PoseRange
    end: PoseRange


RANGE1 = PairKind("range1", RANGE_1, RANGE_1)
RANGE2 = PairKind("range2", RANGE_2A, RANGE_2B)
RANGE2B = PairKind("range2b", RANGE_2B, RANGE_2B)
RANGEB = PairKind("rangeB", RANGE_B, RANGE_B)
RANGE2B_GOAL = PairKind("range2b_goal", RANGE_2B, RANGE_GOAL)
AVOID = PairKind("avoid", RANGE_AVOID, RANGE_AVOID)

#: The pair kinds of each set, drawn with equal probability. Append new sets: a set's index
#: seeds its shards.
SETS: dict[str, tuple[PairKind, ...]] = {
    "A": (RANGE1, RANGE2),
    "B": (RANGEB, RANGE2B),
    "C": (RANGEB, RANGE2B),
    "heldout": (RANGE1, RANGE2, RANGE2B),
    "avoid": (AVOID,),
    "fine": (RANGE2B, RANGE2B_GOAL),
}
#: The paper's sizes (§6.2) and ours for the sets it does not size.
DEFAULT_SIZES = {
    "A": 20_000,
    "B": 20_000,
    "C": 12_000,
    "heldout": 1_500,
    "avoid": 20_000,
    "fine": 20_000,
}


def fig5_scene(rng: np.random.Generator) -> Scene:
    """The Fig. 5 cuboid alone, at a random position and yaw."""
    x, y = rng.uniform(*TARGET_AREA[0]), rng.uniform(*TARGET_AREA[1])
    yaw = rng.uniform(-math.pi, math.pi)
    target = {
        "id": "target",
        "kind": "box",
        "role": "target",
        "size": list(FIG5_CUBOID),
        "position": [x, y, TABLE["height"] + FIG5_CUBOID[2] / 2],
        "quaternion": yaw_quaternion(yaw),
    }
    return scene_from_dict({"table": TABLE, "objects": [target], "source": "dataset A"})


class SceneSampler:
    """One scene in the twin, and reachable, collision-free wrist views of its target.

    Args:
        scene: the scene.
        kin: the camera's kinematics (the same for every scene).
        width: image width [px].
        height: image height [px].
    """

    def __init__(self, scene: Scene, kin: ArmKinematics, width: int, height: int) -> None:
        self.world = World(scene)
        self.kin = kin
        self.goal = goal_pose(self.world, kin)
        self.renderer = CameraRenderer(self.world.model, CAMERA_NAME, width, height)
        self.k = intrinsics(self.world.model, self.world.camera_id, width, height)
        self.reference = target_reference(self.world)
        self.centre = np.asarray(scene.target.position)

    def sees_target(self, camera_pose: np.ndarray) -> bool:
        """The target's reference point lies inside the image, clear of the margin."""
        u, v, z = project(self.reference, camera_pose, self.k)[0]
        mu, mv = VIEW_MARGIN * self.k.width, VIEW_MARGIN * self.k.height
        return bool(z > 0 and mu <= u <= self.k.width - mu and mv <= v <= self.k.height - mv)

    def usable(self, q: np.ndarray) -> bool:
        """No robot contact, and the target in view."""
        self.world.set_arm(q)
        return not self.world.robot_contacts() and self.sees_target(self.world.camera_pose())

    def reach(
        self, rng: np.random.Generator, r: PoseRange, around: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Joint angles of a usable pose of range ``r`` (over ``around`` or the target)."""
        point = self.centre if around is None else around
        pose = sample_pose(rng, r, point, self.goal.camera_pose[:3, :3])
        if not self.sees_target(pose):
            return None  # cheaper to know before the IK
        try:
            return solve_ik(
                self.kin, pose, [self.goal.q], accept=self.usable, random_restarts=2, rng=rng
            ).q
        except UnreachableError:
            return None

    def view(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The wrist image and camera pose at ``q``."""
        self.world.set_arm(q)
        return self.renderer.rgb(self.world.data), self.world.camera_pose()

    def close(self) -> None:
        """Free the renderer."""
        self.renderer.close()


class Sample(NamedTuple):
    """One generated example, before it is stacked into a shard."""

    images: np.ndarray  # (V, H, W, 3) uint8
    label: np.ndarray  # (6,) or (180,)
    poses: np.ndarray  # (V, 4, 4)
    joints: np.ndarray  # (V, 6)
    pair: int
    scene: Scene


def _approach_samples(
    rng: np.random.Generator, kinds: tuple[PairKind, ...], draw: Callable[[], Scene], s: dict
) -> list[Sample]:
    """Up to PAIRS_PER_SCENE pairs from one scene."""
    sampler = SceneSampler(draw(), s["kin"], s["width"], s["height"])
    out = []
    try:
        for _ in range(PAIRS_PER_SCENE):
            p = int(rng.integers(len(kinds)))
            q1 = sampler.reach(rng, kinds[p].start)
            q2 = sampler.reach(rng, kinds[p].end) if q1 is not None else None
            if q2 is None:
                continue
            (im1, T1), (im2, T2) = sampler.view(q1), sampler.view(q2)
            label = pose_difference(T1, T2)
            views = np.stack([im1, im2]), label, np.stack([T1, T2]), np.stack([q1, q2])
            out.append(Sample(*views, p, sampler.world.scene))
    finally:
        sampler.close()
    return out


def _avoid_samples(rng: np.random.Generator, s: dict) -> list[Sample]:
    """Up to POSES_PER_AVOID_SCENE safety maps from one scene whose obstacles surround a point.

    The point (where the hand will be) is drawn within 60 mm of the target; obstacles are put
    75-115 mm from it and the hand within 5 mm of it, so every obstacle's centre lies 70-120 mm
    horizontally from the hand, as §6.3 asks.
    """
    anchor = rng.uniform(-0.06, 0.06, 2)
    n = int(rng.integers(0, 4))
    scene = random_scene(rng, obstacles=n, anchor=tuple(anchor), distance=(0.075, 0.115))
    sampler = SceneSampler(scene, s["kin"], s["width"], s["height"])
    out = []
    try:
        elements = world_elements(sampler.world)
        around = sampler.centre + (anchor[0], anchor[1], 0.0)
        for _ in range(POSES_PER_AVOID_SCENE):
            q = sampler.reach(rng, RANGE_AVOID, around)
            if q is None:
                continue
            image, T = sampler.view(q)
            label = hand_safety(sampler.world, elements)
            out.append(Sample(image[None], label, T[None], q[None], 0, scene))
    finally:
        sampler.close()
    return out


def _scene_drawer(name: str, rng: np.random.Generator) -> Callable[[], Scene]:
    if name == "A":
        return lambda: fig5_scene(rng)
    if name == "B":
        return lambda: random_scene(rng, obstacles=0)
    if name == "C":
        return lambda: random_scene(rng, obstacles=int(rng.integers(1, 4)))
    return lambda: random_scene(rng)


class ShardTask(NamedTuple):
    """Everything a worker needs to write one shard."""

    folder: Folder
    set_name: str
    index: int
    count: int
    seed: int
    width: int
    height: int


_KIN: ArmKinematics | None = None


def make_shard(task: ShardTask) -> int:
    """Generate and write one shard; returns its number of samples."""
    global _KIN
    if _KIN is None:
        _KIN = ArmKinematics(locked=World(fig5_scene(np.random.default_rng(0))).data.qpos.copy())
    set_id = list(SETS).index(task.set_name)
    rng = np.random.default_rng([task.seed, set_id, task.index])
    s = {"kin": _KIN, "width": task.width, "height": task.height}
    samples: list[Sample] = []
    draw = _scene_drawer(task.set_name, rng)
    while len(samples) < task.count:
        try:
            if task.set_name == "avoid":
                samples += _avoid_samples(rng, s)
            else:
                samples += _approach_samples(rng, SETS[task.set_name], draw, s)
        except (SceneRejected, UnreachableError):
            continue  # a scene whose goal is out of reach: draw another
    samples = samples[: task.count]
    scenes: list[Scene] = []
    for x in samples:
        if not scenes or scenes[-1] is not x.scene:
            scenes.append(x.scene)
    scene_index = {id(sc): i for i, sc in enumerate(scenes)}
    write_shard(
        task.folder,
        task.index,
        {
            "images": np.stack([x.images for x in samples]),
            "labels": np.stack([x.label for x in samples]).astype(np.float32),
            "poses": np.stack([x.poses for x in samples]),
            "joints": np.stack([x.joints for x in samples]),
            "pairs": np.array([x.pair for x in samples], dtype=np.int8),
            "scenes": np.array([scene_index[id(x.scene)] for x in samples], dtype=np.int16),
        },
        [sc.model_dump(mode="json") for sc in scenes],
    )
    return len(samples)


def plan(
    folder: Folder, set_name: str, size: int, seed: int, width: int, height: int, shard_size: int
) -> list[ShardTask]:
    """Write or check ``dataset.json`` and list the shards still to generate.

    Raises:
        DatasetError: the folder holds a data set made with other settings.
    """
    if set_name not in SETS:
        raise DatasetError(f"set {set_name!r}: choose one of {', '.join(SETS)}")
    shards = math.ceil(size / shard_size)
    manifest = {
        "version": VERSION,
        "set": set_name,
        "size": size,
        "seed": seed,
        "width": width,
        "height": height,
        "shard_size": shard_size,
        "shards": shards,
        "pairs": [k.name for k in SETS[set_name]],
        "views": 1 if set_name == "avoid" else 2,
        "labels": "G_n of eq. (1), 180 values"
        if set_name == "avoid"
        else "dx of twin.pose: [m, m, m, rad, rad, rad], camera frame of Image 1",
    }
    if has_manifest(folder):
        old = read_manifest(folder)
        for key in IDENTITY:
            if old.get(key) != manifest[key]:
                raise DatasetError(
                    f"{folder}/dataset.json: {key} is {old.get(key)!r}, this run asks "
                    f"{manifest[key]!r}; use another --out or the same settings to resume"
                )
    write_manifest(folder, manifest)
    tasks = []
    for i in range(shards):
        count = min(shard_size, size - i * shard_size)
        if shard_length(folder, i) != count:
            tasks.append(ShardTask(folder, set_name, i, count, seed, width, height))
    return tasks


def generate(
    tasks: list[ShardTask],
    workers: int,
    on_shard: Callable[[int], None] = lambda n: None,
    ray_address: str | None = None,
) -> None:
    """Run the shard tasks: in this process (``workers`` 1), a pool of processes, or on Ray.

    Workers are spawned, not forked: each opens its own EGL context. ``ray_address``
    ``"local"`` starts a Ray instance of ``workers`` CPUs on this host; any other address joins
    that cluster, whose workers must reach the data folder (shared storage) and have
    twinservo installed. Every shard is one task, seeded by (seed, set, shard) and renamed
    into place when complete, so pool and Ray, at any worker count, write the same bytes.
    """
    if ray_address is not None:
        _generate_on_ray(tasks, workers, on_shard, ray_address)
        return
    if workers <= 1:
        for t in tasks:
            on_shard(make_shard(t))
        return
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        for n in pool.imap_unordered(make_shard, tasks):
            on_shard(n)


def check_ray(address: str | None) -> None:
    """Refuse, before anything is written, a Ray instance this host cannot start.

    Raises:
        DatasetError: a local instance from an interpreter whose path has a space, whose
            workers Ray cannot start (it would hang until killed).
    """
    if address == "local" and " " in sys.executable:
        raise DatasetError(
            f"--ray: Ray's local workers do not start from an interpreter whose path has a "
            f"space ({sys.executable}); use the process pool (--workers N without --ray), or "
            "a checkout or venv in a path without spaces"
        )


def _generate_on_ray(
    tasks: list[ShardTask], workers: int, on_shard: Callable[[int], None], address: str
) -> None:
    """Each shard a Ray task of one CPU; the progress is fed as tasks finish."""
    check_ray(address)
    import ray

    local = address == "local"
    ray.init(
        address=address,
        num_cpus=workers if local else None,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}},
    )
    try:
        shard = ray.remote(num_cpus=1)(make_shard)
        pending = [shard.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending)
            on_shard(ray.get(done[0]))
    finally:
        ray.shutdown()


def check_folder(folder: Folder) -> dict:
    """The manifest of a complete data set folder.

    Raises:
        DatasetError: shards missing or incomplete.
    """
    m = read_manifest(folder)
    missing = [
        i
        for i in range(m["shards"])
        if shard_length(folder, i) != min(m["shard_size"], m["size"] - i * m["shard_size"])
    ]
    if missing:
        raise DatasetError(
            f"{folder}: {len(missing)} of {m['shards']} shards missing or incomplete "
            f"(first: shard_{missing[0]:05d}); rerun the same `twin dataset` command to resume"
        )
    return m
