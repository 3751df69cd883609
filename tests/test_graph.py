"""rmw_zenoh's graph: our tokens byte for byte, and ROS-style peers that know only the graph.

The golden strings are derived by hand from rmw_zenoh_cpp's released sources (ros2-gbp/
rmw_zenoh-release, tags release/jazzy/rmw_zenoh_cpp/0.2.10-1 and
release/humble/rmw_zenoh_cpp/0.1.9-1): ``src/detail/liveliness_utils.cpp`` (Entity's
constructor joins ``@ros2_lv``, domain, zid, node id, entity id, NN|MP|MS, the enclave,
namespace and node name with '/' mangled to '%', then topic, type, type hash and
``qos_to_keyexpr``; TopicInfo's data key is ``<domain>/<topic without its slashes>/<type>/
<hash>``), ``src/detail/qos.cpp`` (defaults: reliable, volatile, keep last 42) and, for Humble,
``src/rmw_zenoh.cpp`` (the literal ``TypeHashNotSupported``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from control.embedded import embedded_mock, free_loopback_endpoint
from drivers.bus import BusConfig, open_session
from drivers.client import BusDriver
from drivers.errors import DriverLost, MalformedMessage
from drivers.graph import Entity, gid, qos_chunk, read_graph
from drivers.limits import LARM_HOME
from drivers.protocol import Attachment, encode_command

from .conftest import EXAMPLE_SCENE, ROOT, run_control

HOME = np.array(LARM_HOME)
NAMES = tuple(f"LARM_JOINT{i}" for i in range(6))
ZID = "7a1f03c2b5e94d8f9e0a6b1c2d3e4f50"
STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
# As `ros2 topic info -v` prints them on Jazzy (JointTrajectory's from a public Jazzy log).
TRAJ_HASH = "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"
STATE_TYPE = "sensor_msgs::msg::dds_::JointState_"
TRAJ_TYPE = "trajectory_msgs::msg::dds_::JointTrajectory_"


def _entity(kind: str, eid: int, node: str, topic: str, dds: str, hash_: str) -> Entity:
    return Entity(0, ZID, 0, eid, kind, "/hiro", node, topic, dds, hash_, qos_chunk())


@pytest.mark.parametrize(
    ("distro", "state_hash", "traj_hash"),
    [("jazzy", STATE_HASH, TRAJ_HASH), ("humble", "TypeHashNotSupported", "TypeHashNotSupported")],
)
def test_tokens_and_keys_are_rmw_zenohs_byte_for_byte(
    distro: str, state_hash: str, traj_hash: str
) -> None:
    """Node, publisher and subscription tokens and the data keys of our two main topics."""
    cfg = BusConfig(distro=distro)
    assert cfg.state_key == f"0/hiro/joint_states/{STATE_TYPE}/{state_hash}"
    assert cfg.command_key == f"0/hiro/larm_controller/command/{TRAJ_TYPE}/{traj_hash}"
    node = Entity(0, ZID, 0, 0, "NN", "/hiro", "driver")
    assert node.token() == f"@ros2_lv/0/{ZID}/0/0/NN/%/%hiro/driver"
    pub = _entity("MP", 1, "driver", "/hiro/joint_states", STATE_TYPE, state_hash)
    assert pub.token() == (
        f"@ros2_lv/0/{ZID}/0/1/MP/%/%hiro/driver/%hiro%joint_states/{STATE_TYPE}/{state_hash}"
        "/::,1:,:,:,,"
    )
    sub = _entity("MS", 2, "driver", "/hiro/larm_controller/command", TRAJ_TYPE, traj_hash)
    assert sub.token() == (
        f"@ros2_lv/0/{ZID}/0/2/MS/%/%hiro/driver/%hiro%larm_controller%command/{TRAJ_TYPE}/"
        f"{traj_hash}/::,1:,:,:,,"
    )
    for e in (node, pub, sub):
        assert Entity.parse(e.token()) == e


def test_qos_chunk_writes_only_what_differs_from_rmw_zenohs_defaults() -> None:
    """Keep last 42 is the default (empty), best effort is enum 2; nothing else is written."""
    assert qos_chunk(42) == "::,:,:,:,,"
    assert qos_chunk(10, reliable=False) == "2::,10:,:,:,,"


def test_gid_is_xxh3_128_low_half_first() -> None:
    """XXH3-128("abc") is 06b05ab6733a6185 78af5f94892f3950; rmw_zenoh copies low then high."""
    assert gid("abc") == bytes.fromhex("50392f89945faf78" + "85613a73b65ab006")


@pytest.mark.parametrize(
    "token",
    [
        "@ros2_lv/0/z/0/1/MP/%/%hiro/driver",  # a publisher without its topic
        "@ros2_lv/x/z/0/1/NN/%/%hiro/driver",  # a domain that is no number
        "@other/0/z/0/0/NN/%/%hiro/driver",
        "@ros2_lv/0/z/0/0/XX/%/%hiro/driver",
    ],
)
def test_malformed_tokens_are_refused(token: str) -> None:
    """What rmw_zenoh's Entity::make(keyexpr) rejects, we reject with the token named."""
    with pytest.raises(MalformedMessage, match="graph token"):
        Entity.parse(token)


def test_unknown_distro_is_refused() -> None:
    """--distro is checked against the table: a typo cannot silently change every key."""
    with pytest.raises(ValueError, match="unknown ROS 2 distro 'jazy'; known: humble, jazzy"):
        BusConfig(distro="jazy")


def test_a_graph_only_subscriber_finds_and_decodes_our_joint_states() -> None:
    """A subscriber that knows only rmw_zenoh's graph receives and decodes our joint states.

    Topic, type and hash come from the driver's publisher token, the data key is built from
    them as rmw_zenoh's TopicInfo builds it, and each sample's GID is the token's XXH3 hash.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    store = get_typestore(Stores.ROS2_JAZZY)
    with embedded_mock(HOME, cfg), open_session(cfg, listen=False) as s:
        graph = read_graph(s, 0)
        pubs = [e for e in graph if e.kind == "MP" and e.topic == "/hiro/joint_states"]
        assert [(e.node, e.dds_type, e.type_hash) for e in pubs] == [
            ("driver", STATE_TYPE, STATE_HASH)
        ]
        assert {(e.kind, e.topic) for e in graph if e.node == "driver"} == {
            ("NN", ""),
            ("MP", "/hiro/joint_states"),
            ("MS", "/hiro/larm_controller/command"),
            ("MS", "/hiro/lhand_controller/command"),
        }
        pub = pubs[0]
        key = f"{pub.domain}/{pub.topic.strip('/')}/{pub.dds_type}/{pub.type_hash}"
        got: list[tuple[bytes, bytes]] = []
        sub = s.declare_subscriber(
            key, lambda x: got.append((x.payload.to_bytes(), x.attachment.to_bytes()))
        )
        deadline = time.monotonic() + 2.0
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
    assert len(got) >= 5
    msg = store.deserialize_cdr(got[-1][0], "sensor_msgs/msg/JointState")
    np.testing.assert_allclose(np.asarray(msg.position)[:6], HOME, atol=1e-9)
    assert Attachment.unpack(got[-1][1]).gid == pub.gid


def _ros_controller(
    s: zenoh.Session, name: str = "ros_arm_commander", type_hash: str = TRAJ_HASH
) -> tuple[Entity, list]:
    """What an rmw_zenoh node with a JointTrajectory publisher declares: its tokens only."""
    zid = str(s.info.zid())
    node = Entity(0, zid, 0, 0, "NN", "/", name)
    pub = Entity(
        0, zid, 0, 1, "MP", "/", name, "/hiro/larm_controller/command",
        TRAJ_TYPE, type_hash, "::,10:,:,:,,",
    )  # fmt: skip
    tokens = [s.liveliness().declare_token(e.token()) for e in (node, pub)]
    return pub, tokens


def test_a_ros_style_publisher_commands_the_mock_arm_and_counts_as_its_controller() -> None:
    """An rmw_zenoh-style publisher moves the arm and counts as its controller.

    It holds no `alive/controller` token: its publisher token in the graph keeps the watchdog
    from holding, and once the token goes the watchdog holds ("controller gone").
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    target = HOME + np.array([0.04, -0.03, 0.02, 0.0, 0.0, 0.0])
    with embedded_mock(HOME, cfg) as server, open_session(cfg, listen=False) as s:
        pub, tokens = _ros_controller(s)
        time.sleep(0.2)
        for seq in range(15):  # 12.5 Hz, like the servo loop
            s.put(
                cfg.command_key,
                encode_command(NAMES, target, 0.08, 0),
                attachment=Attachment(seq, time.time_ns(), pub.gid).pack(),
            )
            time.sleep(0.08)
        reached = server.driver.read_state()
        held_while_present = server.stats["held: controller gone"]
        for t in tokens:
            t.undeclare()
        time.sleep(0.3)
        gone = server.stats["held: controller gone"]
    np.testing.assert_allclose(reached, target, atol=1e-6)
    assert server.applied == list(range(15))
    assert held_while_present == 0
    assert gone == 1


def test_the_driver_joins_an_existing_router_and_still_serves() -> None:
    """The driver joins a router on another port (an rmw_zenohd stand-in) and still serves.

    The controller connects to the router, reads states and commands the arm through it.
    """
    router_ep = free_loopback_endpoint()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", f'["{router_ep}"]')
    with zenoh.open(conf) as router:
        cfg = BusConfig(endpoint=router_ep, connect=router_ep)
        with embedded_mock(HOME, cfg) as server, BusDriver(BusConfig(endpoint=router_ep)) as c:
            q = c.read_state()
            c.send_command(NAMES, q + 0.01, 0.08)
            deadline = time.monotonic() + 1.0
            while not server.applied and time.monotonic() < deadline:
                time.sleep(0.01)
            names = {e.node for e in read_graph(router, 0)}
        assert server.applied == [1]
        assert names == {"driver", "controller"}


def test_the_driver_reports_a_router_it_cannot_join() -> None:
    """No router at --connect: one line naming it, not a hang."""
    from drivers.errors import DriverError

    cfg = BusConfig(connect=free_loopback_endpoint())
    with pytest.raises(DriverError, match="cannot join the router at tcp/127.0.0.1:"):
        open_session(cfg, listen=True)


def test_production_acl_lets_only_the_controller_announce_a_command_publisher(production) -> None:
    """With the production ACL only the controller may announce a command publisher.

    Unauthenticated: no session. Of an observer's graph tokens its node and subscription are
    seen, its command-publisher token is refused (so it cannot pose as the controller); the
    controller's own publisher tokens reach the graph.
    """
    endpoint, server = production
    with pytest.raises(DriverLost, match="credentials refused"):
        open_session(BusConfig(endpoint=endpoint), listen=False)
    observer = BusConfig(endpoint=endpoint, user="observer", password="o-secret")
    controller = BusConfig(endpoint=endpoint, user="controller", password="c-secret")
    with open_session(observer, listen=False) as s:
        pub, tokens = _ros_controller(s)
        sub = pub._replace(entity_id=2, kind="MS", topic="/hiro/joint_states")
        sub = sub._replace(dds_type=STATE_TYPE, type_hash=STATE_HASH)
        tokens.append(s.liveliness().declare_token(sub.token()))
        time.sleep(0.3)
        with BusDriver(controller) as c:
            c.read_state()
            seen = read_graph(c._session, 0)
        observer_kinds = {e.kind for e in seen if e.node == "ros_arm_commander"}
        watched = set(server._tokens)
        for t in tokens:
            t.undeclare()
    assert observer_kinds == {"NN", "MS"}
    assert {e.kind for e in seen if e.node == "controller"} == {"NN", "MP", "MS"}
    assert not any("ros_arm_commander" in k for k in watched)


def test_graph_command_lists_nodes_and_topics_as_ros2_does() -> None:
    """`drivers graph` against a running mock: its node, topics with ROS type names, GIDs."""
    from typer.testing import CliRunner

    from drivers.cli import app

    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(HOME, cfg):
        result = CliRunner().invoke(app, ["graph", "--endpoint", cfg.endpoint])
    assert result.exit_code == 0, result.output
    assert "  /hiro/driver\n" in result.output
    assert "  /hiro/joint_states [sensor_msgs/msg/JointState]\n" in result.output
    assert (
        "  /hiro/larm_controller/command [trajectory_msgs/msg/JointTrajectory]\n" in result.output
    )
    assert "publisher of /hiro/driver, gid " in result.output


@pytest.mark.parametrize(
    "argv",
    [
        ["drivers", "serve", "--driver", "mock", "--distro", "foxy"],
        ["drivers", "record", "--out", "x.mcap", "--distro", "foxy"],
        ["control", "servo", "--driver", "mock", "--distro", "foxy"],
    ],
)
def test_an_unknown_distro_is_one_line_and_exit_2(argv: list[str]) -> None:
    """Before any session opens: the option, the bad value and the known distros."""
    from typer.testing import CliRunner

    from control.cli import app as control_app
    from drivers.cli import app as drivers_app

    app = drivers_app if argv[0] == "drivers" else control_app
    result = CliRunner().invoke(app, argv[1:])
    assert result.exit_code == 2
    assert result.output.splitlines() == [
        "error: --distro: unknown ROS 2 distro 'foxy'; known: humble, jazzy, kilted"
    ]


def test_graph_command_without_a_driver_exits_1_naming_the_endpoint() -> None:
    """Nothing listens: one line naming the endpoint, exit 1."""
    from typer.testing import CliRunner

    from drivers.cli import app

    endpoint = free_loopback_endpoint()
    result = CliRunner().invoke(app, ["graph", "--endpoint", endpoint])
    assert result.exit_code == 1
    assert f"no driver reachable at {endpoint}" in result.output


def test_a_publisher_of_another_type_hash_is_no_controller() -> None:
    """A command publisher whose type hash is not the bus's is no controller.

    A Humble node (TypeHashNotSupported) on a Jazzy bus puts on another key: its token is not
    presence, so it holds no arm and a command beside it is dropped.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(HOME, cfg) as server, open_session(cfg, listen=False) as s:
        humble, tokens = _ros_controller(s, "humble_commander", "TypeHashNotSupported")
        time.sleep(0.2)
        s.put(
            cfg.command_key,
            encode_command(NAMES, HOME + 0.01, 0.08, 0),
            attachment=Attachment(0, time.time_ns(), humble.gid).pack(),
        )
        time.sleep(0.3)
        for t in tokens:
            t.undeclare()
    assert server.applied == []
    assert server.stats["not-holder"] == 1 and server.holder is None


def test_graph_command_logs_in_behind_the_production_acl(production, monkeypatch) -> None:
    """`drivers graph --user observer` sees the driver; foreign type names print as they are.

    A service's request type keeps rmw_zenoh's shape, a name of no known shape is left alone
    (a foreign node's token must not crash the listing).
    """
    from typer.testing import CliRunner

    from drivers.cli import app
    from drivers.graph import ros_type

    endpoint, _ = production
    monkeypatch.setenv("TWINSERVO_ZENOH_PASSWORD", "o-secret")
    result = CliRunner().invoke(app, ["graph", "--endpoint", endpoint, "--user", "observer"])
    assert result.exit_code == 0, result.output
    assert "  /hiro/driver\n" in result.output
    assert "subscription of /hiro/driver" in result.output
    assert ros_type("example_interfaces::srv::dds_::AddTwoInts_Request_") == (
        "example_interfaces/srv/AddTwoInts_Request"
    )
    assert ros_type("odd_type") == "odd_type"


def test_graph_lists_services_apart_and_hides_hidden_names_as_ros2_does() -> None:
    """A service server's token is a service, not a topic; a '_' name shows only when asked."""
    from typer.testing import CliRunner

    from drivers.cli import app

    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(HOME, cfg), open_session(cfg, listen=False) as s:
        zid = str(s.info.zid())
        node = Entity(0, zid, 0, 0, "NN", "/", "param_node")
        srv = node._replace(
            entity_id=1, kind="SS", topic="/param_node/get_parameters",
            dds_type="rcl_interfaces::srv::dds_::GetParameters_Request_",
            type_hash="RIHS01_" + "0" * 64, qos="::,:,:,:,,",
        )  # fmt: skip
        hidden = Entity(0, zid, 1, 1, "NN", "/", "_ros2cli_daemon")
        tokens = [s.liveliness().declare_token(e.token()) for e in (node, srv, hidden)]
        time.sleep(0.2)
        plain = CliRunner().invoke(app, ["graph", "--endpoint", cfg.endpoint])
        full = CliRunner().invoke(
            app, ["graph", "--endpoint", cfg.endpoint, "--services", "--include-hidden"]
        )
        for t in tokens:
            t.undeclare()
    assert plain.exit_code == 0 and full.exit_code == 0, plain.output + full.output
    assert "get_parameters" not in plain.output and "_ros2cli_daemon" not in plain.output
    assert "services:" not in plain.output
    assert "services:\n  /param_node/get_parameters [rcl_interfaces/srv/GetParameters]\n" in (
        full.output
    )
    assert "  /_ros2cli_daemon\n" in full.output
    topics = full.output.split("topics:")[1].split("services:")[0]
    assert "get_parameters" not in topics


def test_domain_7_end_to_end_from_ros_domain_id(monkeypatch, tmp_path) -> None:
    """ROS_DOMAIN_ID=7: `drivers serve` keys and graph in domain 7, a pick's controller too.

    The driver's command key starts with 7/, `drivers graph` finds it there and not in 0, and
    `control pick --connect` (domain from the same variable) picks with it.
    """
    from typer.testing import CliRunner

    from drivers.cli import app

    endpoint = free_loopback_endpoint()
    env = {**os.environ, "ROS_DOMAIN_ID": "7"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.cli", "serve", "--endpoint", endpoint],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        assert "commands on 7/hiro/larm_controller/command/" in line, line
        monkeypatch.setenv("ROS_DOMAIN_ID", "7")
        seven = CliRunner().invoke(app, ["graph", "--endpoint", endpoint])
        zero = CliRunner().invoke(app, ["graph", "--endpoint", endpoint, "--domain", "0"])
        servo = run_control(
            "pick", "--driver", "mock", "--connect", endpoint, "--policy", "oracle",
            "--scene", str(EXAMPLE_SCENE), "--out", str(tmp_path / "pick"),
            env={"ROS_DOMAIN_ID": "7"},
        )  # fmt: skip
    finally:
        proc.kill()
        proc.wait(10)
    assert "  /hiro/driver\n" in seven.output
    assert "/hiro/driver" not in zero.output
    assert servo.returncode == 0, servo.stderr
    assert "grasped" in servo.stdout
