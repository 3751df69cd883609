"""The learned and IBVS policies: the shipped model, one-shot estimates, servo sessions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from control import networks
from control.checkpoint import SHIPPED, CheckpointError, load_network, to_batch
from control.config import ServoConfig
from control.networks import (
    ApproachNet,
    SessionApproach,
    build_network,
    network_config,
    session_avoid,
)
from control.policies import LearnedPolicy, OraclePolicy, policy_factory
from control.policies.ibvs import IBVSPolicy, cross_corners
from control.servo import ServoLoop
from control.session import random_start
from drivers.mock import MockDriver
from perception import load_scene
from twin.camera import CameraRenderer
from twin.examples import EXAMPLE_SCENE, TARGET_ONLY_SCENE
from twin.goal import goal_pose
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.pose import invert_difference, pose_difference
from twin.ranges import RANGE_2B, sample_pose
from twin.world import World

TARGET_ONLY = TARGET_ONLY_SCENE
WITH_OBSTACLE = EXAMPLE_SCENE


@pytest.fixture(scope="module")
def twin():
    """The target_only scene, its goal, a 128x96 wrist renderer and the goal image."""
    world = World(load_scene(TARGET_ONLY))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    goal = goal_pose(world, kin)
    renderer = CameraRenderer(world.model, "wrist_cam", 128, 96)
    world.set_arm(goal.q)
    goal_image = renderer.rgb(world.data)
    yield world, kin, goal, renderer, goal_image
    renderer.close()


def _near_goal_views(twin, n: int, seed: int = 0):
    """(image, true Δx to the goal) at n Range 2b poses."""
    world, kin, goal, renderer, _ = twin
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        centre = np.asarray(world.scene.target.position)
        pose = sample_pose(rng, RANGE_2B, centre, goal.camera_pose[:3, :3])
        world.set_arm(solve_ik(kin, pose, [goal.q]).q)
        true = pose_difference(world.camera_pose(), goal.camera_pose)
        out.append((renderer.rgb(world.data), true))
    return out


def test_shipped_model_loads_with_no_flags_and_fits_20_mb():
    """The default model folder holds both networks, 128x96, under 20 MB in all."""
    policy = LearnedPolicy.load()
    assert policy.image_size == (ServoConfig().width, ServoConfig().height)
    size = sum(p.stat().st_size for p in SHIPPED.iterdir())
    assert size <= 20e6
    assert (SHIPPED / "MODEL_CARD.md").is_file()


def test_learned_estimates_near_the_goal(twin):
    """On Range 2b views of an unseen placement, CNN_approach's mean error is a few mm/deg."""
    world, *_, goal_image = twin
    policy = LearnedPolicy.load()
    errors = np.array(
        [policy.act(img, goal_image, world).v_g - true for img, true in _near_goal_views(twin, 20)]
    )
    mae = np.abs(errors).mean(0)
    assert np.all(mae[:3] < 0.004), mae[:3] * 1000  # [m]
    assert np.all(np.degrees(mae[3:]) < 2.0), np.degrees(mae[3:])
    g = policy.act(goal_image, goal_image, world).safety()
    assert g.shape == (180,) and 0 <= g.min() and g.max() <= 1


def _reads_as_the_network(
    session: SessionApproach, net: ApproachNet, x: torch.Tensor, goal: torch.Tensor
) -> torch.Tensor:
    """Asserts the session's readings, one way and both ways, are the network's to 1e-6.

    Returns the network's Δx from ``x`` to ``goal``.
    """
    session.set_goal(goal)
    with torch.inference_mode():
        forward, backward = net.predict(x, goal)[0], net.predict(goal, x)[0]
        torch.testing.assert_close(session.one_way(x), forward, atol=1e-6, rtol=0)
        torch.testing.assert_close(
            session.both_ways(x), torch.stack([forward, backward]), atol=1e-6, rtol=0
        )
    return forward


def test_session_network_matches_the_network(twin):
    """The servo's runtime: goal encoded once, one way, both ways, and CNN_avoid: eager to 1e-6."""
    net = load_network(SHIPPED, "approach", "approach_fine")
    session = SessionApproach(net)
    (current, _), *_ = _near_goal_views(twin, 1, seed=3)
    x, goal = to_batch(current), to_batch(twin[-1])
    with pytest.raises(RuntimeError, match="set_goal"):
        session.one_way(x)
    _reads_as_the_network(session, net, x, goal)
    avoid = load_network(SHIPPED, "avoid")
    with torch.inference_mode():
        torch.testing.assert_close(session_avoid(avoid)(x), avoid.predict(x), atol=1e-6, rtol=0)
    one_way = SessionApproach(net, readings=("one_way",))  # as the policy's coarse network
    one_way.set_goal(goal)
    assert torch.equal(one_way.one_way(x), session.one_way(x))
    with pytest.raises(RuntimeError, match="both_ways was not among the readings prepared"):
        one_way.both_ways(x)


def test_a_network_on_row_bands_runs_in_the_runtime_as_in_torch(tmp_path, monkeypatch):
    """A map tall enough for the row-band correlation (the paper preset's form): eager's Δx."""
    monkeypatch.setenv("TWINSERVO_CACHE", str(tmp_path))
    bands, row_bands = [], networks._row_bands

    def spied(*args: torch.Tensor | int) -> torch.Tensor:
        bands.append(args)
        return row_bands(*args)

    monkeypatch.setattr(networks, "_row_bands", spied)
    torch.manual_seed(0)
    config = network_config(
        "approach", width=256, height=192, channels=4, fc=16, max_displacement=2
    )
    net = ApproachNet(config).eval()
    rng = np.random.default_rng(0)
    x, goal = (
        torch.from_numpy(rng.integers(0, 256, (1, 192, 256, 3), dtype=np.uint8)) for _ in "ab"
    )
    forward = _reads_as_the_network(SessionApproach(net), net, x, goal)
    assert bands and forward.abs().max() > 1e-3


def test_cnn_avoid_runs_ahead_beside_cnn_approach_where_obstacles_are(twin):
    """Where the scene has an obstacle, CNN_avoid runs ahead; elsewhere only when asked.

    With an obstacle, CNN_avoid starts on the worker with each image: its G equals the
    network's read in turn, and an error of a reading nobody asked for surfaces at the next
    step. Without one, it runs only when asked.
    """
    *_, goal_image = twin
    policy = LearnedPolicy.load()
    avoid = session_avoid(policy.avoid)
    (current, _), *_ = _near_goal_views(twin, 1, seed=5)
    with torch.inference_mode():
        expected = avoid(to_batch(current))[0].double().numpy()
    obstacles = World(load_scene(WITH_OBSTACLE))
    out = policy.act(current, goal_image, obstacles)
    ahead = policy._ahead
    assert ahead is not None
    ahead.result(timeout=10)  # finished without the loop asking for it
    np.testing.assert_array_equal(out.safety(), expected)

    policy.act(current, goal_image, twin[0])  # target only
    assert policy._ahead is None
    np.testing.assert_array_equal(policy.act(current, goal_image, twin[0]).safety(), expected)

    def broken(x):
        raise RuntimeError("CNN_avoid failed")

    policy._avoid = broken
    policy.act(current, goal_image, obstacles)  # its G is never asked for
    with pytest.raises(RuntimeError, match="CNN_avoid failed"):
        policy.act(current, goal_image, obstacles)


def test_fine_reading_both_ways_is_closer_than_one(twin):
    """Near the goal the policy steps by the mean of the fine net's two readings.

    On Range 2b views that mean errs less than the forward reading alone.
    """
    world, *_, goal_image = twin
    fine = load_network(SHIPPED, "approach", "approach_fine")
    hands_over = _constant_net([0.0] * 6)  # a coarse net that always sees the goal near
    policy = LearnedPolicy(hands_over, LearnedPolicy.load().avoid, fine)
    one, two = [], []
    for image, true in _near_goal_views(twin, 20, seed=5):
        v_g = policy.act(image, goal_image, world).v_g
        if policy.stage != "fine":  # the fine net reads the view outside its 10 mm / 5°
            continue
        with torch.inference_mode():
            x, goal = to_batch(image), to_batch(goal_image)
            forward = fine.predict(x, goal)[0].double().numpy()
            backward = invert_difference(fine.predict(goal, x)[0].double().numpy())[0]
        np.testing.assert_allclose(v_g, (forward + backward) / 2, atol=1e-6)
        one.append(np.abs(forward - true))
        two.append(np.abs(v_g - true))
    assert len(two) >= 15
    assert np.mean(two) < np.mean(one), (np.mean(two), np.mean(one))


def _session(twin, policy, seed: int):
    world, kin, goal, _, _ = twin
    config = ServoConfig.for_policy(policy.name)
    loop = ServoLoop(world, kin, policy, goal.q, goal.camera_pose, config)
    try:
        q0 = random_start(world, kin, goal.camera_pose, np.random.default_rng(seed), loop)
        with MockDriver(q0) as arm:
            return loop.run(arm)
    finally:
        loop.close()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learned_servo_converges_from_range1(twin, seed):
    """The shipped networks bring the hand from a Range 1 start to within 5 mm / 2 degrees."""
    result = _session(twin, LearnedPolicy.load(), seed)
    last = result.ticks[-1]
    assert result.status == "converged", result.reason
    assert np.linalg.norm(last.error_mm) < 5.0 and np.linalg.norm(last.error_deg) < 2.0


def test_ibvs_features_and_servo(twin):
    """The cross's corners form a square at the image centre; IBVS converges to 3 mm / 0.5°."""
    world, _, goal, _, goal_image = twin
    corners = cross_corners(goal_image)
    assert corners is not None
    sides = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
    assert sides.max() - sides.min() < 2.0  # px: a square seen from straight above
    assert np.allclose(corners.mean(0), (63.5, 47.5), atol=2.0)
    result = _session(twin, IBVSPolicy(), 0)
    last = result.ticks[-1]
    assert result.status == "converged", result.reason
    assert np.linalg.norm(last.error_mm) < 3.0 and np.linalg.norm(last.error_deg) < 0.5


def test_ibvs_without_the_cross_does_not_move(twin):
    """An image with no red pixels gives a zero step (and no crash)."""
    world, *_, goal_image = twin
    out = IBVSPolicy().act(np.full_like(goal_image, 200), goal_image, world)
    assert np.all(out.v_g == 0)


def test_factory_names_what_is_wrong(tmp_path: Path):
    """Unknown policy, a missing model folder and a size mismatch are reported."""
    with pytest.raises(ValueError, match="choose one of learned, oracle, ibvs"):
        policy_factory("magic")
    with pytest.raises(CheckpointError, match="approach.json: not found"):
        policy_factory("learned", tmp_path)
    with pytest.raises(CheckpointError, match="networks take 128x96 images, the loop renders"):
        policy_factory("learned", SHIPPED, (640, 480))
    assert policy_factory("oracle") is OraclePolicy


def test_a_model_with_non_finite_weights_is_refused_naming_the_tensor(tmp_path: Path):
    """A NaN weight would reach the loop as a NaN step: refused at load, naming the file."""
    import shutil

    from safetensors.torch import load_file, save_file

    for name in ("avoid.json", "avoid.safetensors"):
        shutil.copy(SHIPPED / name, tmp_path / name)
    weights = load_file(str(tmp_path / "avoid.safetensors"))
    weights["head.fc.0.weight"][3, 7] = float("nan")
    save_file(weights, str(tmp_path / "avoid.safetensors"))
    with pytest.raises(CheckpointError, match=r"avoid.safetensors: non-finite values in head.fc.0"):
        load_network(tmp_path, "avoid")
    assert {p.dtype for p in load_network(SHIPPED, "avoid").parameters()} == {torch.float32}


def _two_way(dx) -> np.ndarray:
    """The policy's fine step for a network that reads ``dx`` both ways."""
    dx = np.asarray(dx, dtype=float)
    return (dx + invert_difference(dx)[0]) / 2


def _constant_net(dx) -> ApproachNet:
    """An ApproachNet that outputs ``dx`` [m, rad] whatever it sees (last layer zeroed)."""
    net = build_network(network_config("approach", "cpu", label_scale=[0.01] * 6))
    last = net.head.fc[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(dx, dtype=torch.float32) / net.scale)
    return net.eval()


def test_fine_network_takes_over_near_the_goal_and_hands_back(twin):
    """The coarse net's small prediction hands over to the fine one; a large fine one, back."""
    world, *_, goal_image = twin
    image = np.zeros_like(goal_image)
    avoid = LearnedPolicy.load().avoid
    far, near = [0.03, 0, 0, 0, 0, 0], [0.004, 0, 0, 0, 0, np.radians(2)]
    fine_small, fine_large = [0.001, 0, 0, 0, 0, np.radians(1)], [0.02, 0, 0, 0, 0, 0]
    # Read both ways, a constant Δx and its inverse average to nearly nothing.
    fine_step = _two_way(fine_small)
    assert np.abs(fine_step).max() < 1e-5

    coarse_far = LearnedPolicy(_constant_net(far), avoid, _constant_net(fine_small))
    np.testing.assert_allclose(coarse_far.act(image, goal_image, world).v_g, far, atol=1e-6)
    assert coarse_far.stage == "coarse"

    handing = LearnedPolicy(_constant_net(near), avoid, _constant_net(fine_small))
    np.testing.assert_allclose(handing.act(image, goal_image, world).v_g, fine_step, atol=1e-6)
    assert handing.stage == "fine"
    np.testing.assert_allclose(handing.act(image, goal_image, world).v_g, fine_step, atol=1e-6)
    assert handing.stage == "fine"
    # The coarse net now reads the hand as far off: for the same goal the fine net keeps the
    # hand; a new goal starts over with the coarse net, which then keeps it.
    handing._approach = coarse_far._approach
    handing.act(image, goal_image, world)
    assert handing.stage == "fine"
    v_g = handing.act(image, goal_image.copy(), world).v_g
    assert handing.stage == "coarse"
    np.testing.assert_allclose(v_g, far, atol=1e-6)

    refused = LearnedPolicy(_constant_net(near), avoid, _constant_net(fine_large))
    assert refused.act(image, goal_image, world).v_g[0] == pytest.approx(0.004, abs=1e-6)
    assert refused.stage == "coarse"  # the fine net sees 20 mm: out of its range

    back = LearnedPolicy(_constant_net(near), avoid, _constant_net(fine_small))
    back.act(image, goal_image, world)
    assert back.stage == "fine"
    back._fine = refused._fine  # the fine net had the hand and now sees 20 mm
    assert back.act(image, goal_image, world).v_g[0] == pytest.approx(0.004, abs=1e-6)
    assert back.stage == "coarse"


def test_exported_model_is_half_size_and_predicts_as_the_runs(tmp_path: Path):
    """The export copies CNN_approach exactly and CNN_avoid in float16 (G_n to 1e-3)."""
    from safetensors.torch import load_file

    from control.checkpoint import export, has_network, load_network

    out = tmp_path / "m"
    export({"approach": SHIPPED, "avoid": SHIPPED, "approach_fine": SHIPPED}, out)
    assert has_network(out, "approach_fine")
    for stem, dtype in (("approach", torch.float32), ("avoid", torch.float16)):
        tensors = load_file(str(out / f"{stem}.safetensors"))
        assert {t.dtype for t in tensors.values() if t.is_floating_point()} == {dtype}
    x = torch.from_numpy(np.random.default_rng(0).integers(0, 255, (4, 96, 128, 3), np.uint8))
    a, b = load_network(SHIPPED, "approach"), load_network(out, "approach", "approach_fine")
    with torch.inference_mode():
        assert torch.equal(a.predict(x, x.flip(0)), b.predict(x, x.flip(0)))
        g_a = load_network(SHIPPED, "avoid").predict(x)
        g_b = load_network(out, "avoid").predict(x)
        assert torch.allclose(g_a, g_b, atol=1e-3)
    with pytest.raises(CheckpointError, match="not found"):
        export({"approach": tmp_path / "none", "avoid": SHIPPED}, tmp_path / "m")
    assert has_network(tmp_path / "m", "approach_fine")  # a failed export leaves OUT as it was
    assert not (tmp_path / "m.partial").exists()


def test_cylinder_psi_does_not_hold_back_the_hand_over(twin):
    """A cylinder's ψ is dropped, so a coarse ψ of 10° does not keep the fine net out."""
    from types import SimpleNamespace

    _, *_, goal_image = twin
    image = np.zeros_like(goal_image)
    avoid = LearnedPolicy.load().avoid
    coarse, fine = [0.004, 0, 0, 0, 0, np.radians(10)], [0.001, 0, 0, 0, 0, np.radians(1)]
    for kind, stage, x in (("box", "coarse", 0.004), ("cylinder", "fine", _two_way(fine)[0])):
        world = SimpleNamespace(
            scene=SimpleNamespace(target=SimpleNamespace(kind=kind), objects=[])
        )
        policy = LearnedPolicy(_constant_net(coarse), avoid, _constant_net(fine))
        v_g = policy.act(image, goal_image, world).v_g
        assert policy.stage == stage
        assert v_g[0] == pytest.approx(x, abs=1e-6)
        assert v_g[5] == (0.0 if kind == "cylinder" else pytest.approx(np.radians(10), abs=1e-6))
