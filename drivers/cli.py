"""The ``drivers`` command line: the robot-side processes."""

from __future__ import annotations

import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from .base import DriverKind


class ReplayRole(StrEnum):
    """The liveliness token a replay may hold."""

    controller = "controller"
    driver = "driver"


DistroOpt = Annotated[
    str, typer.Option(help="ROS 2 distro of the ROS nodes on the bus: humble, jazzy, kilted")
]
EndpointOpt = Annotated[str, typer.Option(help="the driver's (or its router's) endpoint")]
DomainOpt = Annotated[
    int, typer.Option(envvar="ROS_DOMAIN_ID", help="ROS_DOMAIN_ID of the keys and the graph")
]


def _bus(**fields: object):
    """The bus settings; a bad value (an unknown --distro) is one line and exit 2."""
    from .bus import bus_config

    try:
        return bus_config(**fields)
    except ValueError as err:
        print(f"error: --{err}", file=sys.stderr)
        raise typer.Exit(2) from None


app = typer.Typer(
    help="Robot-side processes: the drivers that execute joint commands.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click errors: one "Error: ..." line naming the option
)


@app.callback()
def main() -> None:
    """Robot-side processes: the drivers that execute joint commands."""


@app.command()
def limits() -> None:
    """Print the joint limits the driver enforces (its own copy, independent of the twin).

    Examples:
        drivers limits
    """
    from rich.console import Console
    from rich.table import Table

    from .limits import LARM_LIMITS

    table = Table("joint", "lower [rad]", "upper [rad]", "velocity [rad/s]")
    for j in LARM_LIMITS:
        table.add_row(j.name, f"{j.lower:+.5f}", f"{j.upper:+.5f}", f"{j.velocity:.3f}")
    Console().print(table)


@app.command()
def serve(
    driver: Annotated[
        DriverKind, typer.Option(help="simulated arm or the robot")
    ] = DriverKind.mock,
    endpoint: Annotated[str, typer.Option(help="zenoh endpoint to listen on")] = (
        "tcp/127.0.0.1:7447"
    ),
    namespace: Annotated[str, typer.Option(help="ROS namespace of the keys")] = "hiro",
    domain: DomainOpt = 0,
    rate: Annotated[float, typer.Option(help="state rate [Hz]")] = 100.0,
    watchdog: Annotated[
        float, typer.Option(help="hold after this long without a command [s]")
    ] = 0.1,
    noise: Annotated[float, typer.Option(help="mock: measurement noise [rad]")] = 0.0,
    robot: Annotated[
        str, typer.Option(help="hiro: the robot PC's zenoh-ROS bridge endpoint")
    ] = "tcp/127.0.0.1:7448",
    robot_distro: Annotated[
        str, typer.Option(help="hiro: noetic (ROS 1 bridge) or a ROS 2 distro")
    ] = "noetic",
    zenoh_config: Annotated[
        Path | None, typer.Option(help="JSON5 zenoh config merged first (auth, ACL, TLS)")
    ] = None,
    connect: Annotated[
        str | None,
        typer.Option(help="join this router (e.g. rmw_zenohd: tcp/HOST:7447) instead of being one"),
    ] = None,
    distro: DistroOpt = "jazzy",
    robot_zenoh_config: Annotated[
        Path | None, typer.Option(help="hiro: JSON5 zenoh config of the bridge link (auth, TLS)")
    ] = None,
    robot_user: Annotated[
        str | None,
        typer.Option(help="hiro: login to the bridge (password from $TWINSERVO_ROBOT_PASSWORD)"),
    ] = None,
) -> None:
    """Run a driver: apply commands from the bus through the safety layer, publish joint states.

    Listens on loopback only unless --endpoint says otherwise; with --connect it listens on
    nothing and joins that router (controllers then connect to the router). Stop with Ctrl-C.

    Examples:
        drivers serve --driver mock
        drivers serve --driver mock --endpoint tcp/127.0.0.1:7450 --noise 0.0005
        drivers serve --driver mock --connect tcp/127.0.0.1:7447 --distro humble
        ROS_DOMAIN_ID=7 drivers serve --driver mock
    """
    import logging
    import os
    import signal
    import threading

    from .errors import DriverError
    from .hiro import HiroConfig, HiroDriver
    from .limits import LARM_HOME
    from .mock import MockDriver
    from .server import DriverServer

    if driver == "sim":
        print("error: --driver sim: the simulated cell is served by `cell serve`", file=sys.stderr)
        raise typer.Exit(2)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    cfg = _bus(
        endpoint=endpoint,
        namespace=namespace,
        domain=domain,
        zenoh_config=zenoh_config,
        connect=connect,
        distro=distro,
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    arm = (
        MockDriver(LARM_HOME, noise=noise)
        if driver == "mock"
        else HiroDriver(
            HiroConfig(
                endpoint=robot,
                distro=robot_distro,
                zenoh_config=robot_zenoh_config,
                user=robot_user,
                password=os.environ.get("TWINSERVO_ROBOT_PASSWORD") if robot_user else None,
            )
        )
    )
    try:
        with arm:
            server = DriverServer(arm, cfg, rate_hz=rate, watchdog_s=watchdog)
            ready = threading.Event()

            def announce() -> None:  # only once the session listens
                if ready.wait(30):
                    where = f"joined {connect}" if connect else f"listening on {endpoint}"
                    print(f"driver {driver} {where}; commands on {cfg.command_key}", flush=True)

            threading.Thread(target=announce, daemon=True).start()
            server.serve(stop, ready)
    except DriverError as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(1) from None
    print(f"stopped: {dict(server.stats)}", flush=True)


@app.command()
def record(
    out: Annotated[Path, typer.Option(help=".mcap file to write")],
    endpoint: EndpointOpt = "tcp/127.0.0.1:7447",
    namespace: Annotated[str, typer.Option(help="ROS namespace of the keys")] = "hiro",
    domain: DomainOpt = 0,
    duration: Annotated[float | None, typer.Option(help="stop after this long [s]")] = None,
    distro: DistroOpt = "jazzy",
) -> None:
    """Record every key of the robot, with schemas and attachments, until Ctrl-C or --duration.

    Examples:
        drivers record --out runs/session.mcap
        drivers record --out runs/10s.mcap --duration 10
    """
    import signal
    import threading

    from .recording import Recorder

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    cfg = _bus(endpoint=endpoint, namespace=namespace, domain=domain, distro=distro)
    with Recorder(cfg, out) as rec:
        print(f"recording {rec.cfg.root_key()} from {endpoint} into {out}", flush=True)
        stop.wait(duration)
    print(f"wrote {rec.count} samples to {out}")


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help=".mcap recording")],
    speed: Annotated[float, typer.Option(help="playback speed factor")] = 1.0,
    endpoint: Annotated[str, typer.Option(help="zenoh endpoint")] = "tcp/127.0.0.1:7447",
    namespace: Annotated[str, typer.Option(help="ROS namespace of the keys")] = "hiro",
    domain: DomainOpt = 0,
    keys: Annotated[str | None, typer.Option(help="only keys containing this text")] = None,
    role: Annotated[ReplayRole | None, typer.Option(help="hold this liveliness token")] = None,
    listen: Annotated[bool, typer.Option(help="listen on the endpoint (stand in for a driver)")] = (
        False
    ),
    distro: DistroOpt = "jazzy",
) -> None:
    """Republish a recording with its original timing.

    Examples:
        drivers replay fixtures/bus/mock_servo.mcap --keys larm_controller --role controller
        drivers replay fixtures/bus/mock_servo.mcap --speed 2
    """
    from .errors import DriverError
    from .recording import replay as run_replay

    if speed <= 0:
        print(f"error: --speed {speed}: must be > 0", file=sys.stderr)
        raise typer.Exit(2)
    try:
        cfg = _bus(endpoint=endpoint, namespace=namespace, domain=domain, distro=distro)
        n = run_replay(file, cfg, speed, keys, role, listen)
    except DriverError as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(2) from None
    print(f"replayed {n} samples from {file}")


@app.command()
def graph(
    endpoint: EndpointOpt = "tcp/127.0.0.1:7447",
    domain: DomainOpt = 0,
    timeout: Annotated[float, typer.Option(help="wait this long for the tokens [s]")] = 1.0,
    user: Annotated[
        str | None, typer.Option(help="zenoh login (password from $TWINSERVO_ZENOH_PASSWORD)")
    ] = None,
    services: Annotated[
        bool, typer.Option(help="list the services too, as `ros2 service list -t`")
    ] = False,
    include_hidden: Annotated[
        bool, typer.Option(help="show hidden names (a part starting with '_'), as ros2's flag")
    ] = False,
) -> None:
    """Print the ROS 2 graph on the bus, as `ros2 node list` and `ros2 topic list -t` show it.

    Read from rmw_zenoh's liveliness tokens: our processes and any ROS 2 node on rmw_zenoh.
    Services are listed apart (--services), never as topics; hidden nodes and topics only
    with --include-hidden. Exits 1 when no driver or router answers at the endpoint.

    Examples:
        drivers graph
        drivers graph --services --include-hidden
        drivers graph --endpoint tcp/192.168.128.10:7447 --user observer
    """
    import os

    from .bus import open_session
    from .errors import DriverError
    from .graph import KINDS, is_hidden, read_graph, ros_type, service_type

    password = os.environ.get("TWINSERVO_ZENOH_PASSWORD") if user else None
    cfg = _bus(endpoint=endpoint, domain=domain, user=user, password=password)
    try:
        with open_session(cfg, listen=False) as session:
            entities = read_graph(session, domain, timeout)
    except DriverError as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(1) from None
    entities = [e for e in entities if include_hidden or not is_hidden(e)]
    endpoints = [e for e in entities if e.kind in ("MP", "MS")]
    nodes = sorted({f"{e.namespace.rstrip('/')}/{e.node}" for e in entities})
    topics: dict[str, set[str]] = {}
    for e in endpoints:
        topics.setdefault(e.topic, set()).add(ros_type(e.dds_type))
    print("nodes:")
    for n in nodes:
        print(f"  {n}")
    print("topics:")
    for t, types in sorted(topics.items()):
        print(f"  {t} [{', '.join(sorted(types))}]")
    if services:
        found: dict[str, set[str]] = {}
        for e in entities:
            if e.kind in ("SS", "SC"):
                found.setdefault(e.topic, set()).add(service_type(e.dds_type))
        print("services:")
        for t, types in sorted(found.items()):
            print(f"  {t} [{', '.join(sorted(types))}]")
    print("endpoints (as `ros2 topic info -v`):")
    for e in endpoints:
        node = f"{e.namespace.rstrip('/')}/{e.node}"
        print(f"  {e.topic}: {KINDS[e.kind]} of {node}, gid {e.gid.hex()}, qos {e.qos}")


if __name__ == "__main__":
    app()
