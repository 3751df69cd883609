"""rmw_zenoh's graph: the liveliness tokens from which ROS 2 tools list nodes and topics.

A ROS 2 process on rmw_zenoh announces each node, publisher and subscription as a zenoh
liveliness token::

    @ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>
        [/<topic>/<dds type>/<type hash>/<qos>]

with every '/' inside a name written as '%'. ``ros2 node list``, ``ros2 topic list -t`` and
``ros2 topic echo`` learn the stack from these alone, and rmw_zenoh stamps each sample with
the GID of its publisher: the XXH3-128 hash of the publisher's token, low 64 bits first, each
half little-endian. The layout, the QoS chunk and the GID rule are those of rmw_zenoh_cpp's
``src/detail/liveliness_utils.cpp`` and ``qos.cpp``, identical for what we declare in the
released humble 0.1.9, jazzy 0.2.10, kilted 0.6.7 and rolling 0.12.0.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import xxhash
import zenoh

from .bus import BusConfig
from .errors import MalformedMessage
from .protocol import TOPIC_TYPES, dds_type, type_hash_chunk

ADMIN_SPACE = "@ros2_lv"
ENCLAVE = "/"  # rcl's default security enclave
Kind = Literal["NN", "MP", "MS"]
KINDS = {"NN": "node", "MP": "publisher", "MS": "subscription", "SS": "service", "SC": "client"}
#: rmw_zenoh's default depth (keep last 42): a token leaves out what equals the default.
DEFAULT_DEPTH = 42


def qos_chunk(depth: int = 1, reliable: bool = True) -> str:
    """The QoS chunk rmw_zenoh writes for a volatile keep-last endpoint of ``depth``.

    Each field is written only where it differs from rmw_zenoh's default (reliable, volatile,
    keep last 42, infinite deadline, lifespan and lease), as the enum's number
    (best effort = 2). Ours: a zenoh put has no queue and a callback keeps the newest sample,
    which is keep last 1.
    """
    depth_str = "" if depth == DEFAULT_DEPTH else str(depth)
    return f"{'' if reliable else '2'}::,{depth_str}:,:,:,,"


def gid(token: str) -> bytes:
    """XXH3-128 of ``token``: its low 64 bits, then its high 64, each little-endian."""
    h = xxhash.xxh3_128_intdigest(token.encode())
    return (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


def mangle(name: str) -> str:
    """A name as one key chunk: rmw_zenoh writes '/' as '%'."""
    return name.replace("/", "%")


def ros_type(dds: str) -> str:
    """``pkg::msg::dds_::Name_`` -> ``pkg/msg/Name``, as ``ros2 topic list -t`` shows it.

    A name of another shape (a foreign node's) is returned as it is.
    """
    parts = dds.split("::")
    if len(parts) != 4:
        return dds
    pkg, kind, _, name = parts
    return f"{pkg}/{kind}/{name.removesuffix('_')}"


def service_type(dds: str) -> str:
    """A service's request or reply type as ``ros2 service list -t`` shows it: ``pkg/srv/Name``."""
    return ros_type(dds).removesuffix("_Request").removesuffix("_Response")


def is_hidden(entity: Entity) -> bool:
    """Whether ros2's CLI hides it by default: a part of its node or topic starts with '_'."""
    names = (entity.namespace, entity.node, entity.topic)
    return any(part.startswith("_") for name in names for part in name.split("/"))


class Entity(NamedTuple):
    """One node, publisher or subscription of rmw_zenoh's graph."""

    domain: int
    zid: str  # the zenoh session's id
    node_id: int
    entity_id: int  # equal to node_id for the node itself
    kind: str  # NN, MP, MS (SS, SC: services, which we do not declare)
    namespace: str  # the node's, fully qualified ("/hiro")
    node: str
    topic: str = ""  # fully qualified ("/hiro/joint_states"); empty for a node
    dds_type: str = ""
    type_hash: str = ""  # RIHS01_<sha256>, or TypeHashNotSupported on Humble
    qos: str = ""
    enclave: str = ENCLAVE

    def token(self) -> str:
        """The liveliness key expression, byte for byte as rmw_zenoh builds it."""
        parts = [ADMIN_SPACE, str(self.domain), self.zid, str(self.node_id), str(self.entity_id)]
        parts += [self.kind, mangle(self.enclave), mangle(self.namespace), mangle(self.node)]
        if self.kind != "NN":
            parts += [mangle(self.topic), mangle(self.dds_type), mangle(self.type_hash), self.qos]
        return "/".join(parts)

    @property
    def gid(self) -> bytes:
        """The 16-byte GID rmw_zenoh derives from the token (and puts in each attachment)."""
        return gid(self.token())

    @classmethod
    def parse(cls, token: str) -> Entity:
        """The entity a token announces.

        Raises:
            MalformedMessage: not a graph token rmw_zenoh would accept.
        """
        parts = token.split("/")
        if len(parts) < 9 or parts[0] != ADMIN_SPACE or any(not p for p in parts):
            raise MalformedMessage(f"graph token {token!r}: not @ros2_lv/<8 non-empty chunks>")
        kind = parts[5]
        if kind not in KINDS or (kind != "NN" and len(parts) < 13):  # rolling may add a 14th
            raise MalformedMessage(f"graph token {token!r}: {kind!r} with {len(parts)} chunks")
        try:
            domain, nid, eid = int(parts[1]), int(parts[3]), int(parts[4])
        except ValueError:
            raise MalformedMessage(f"graph token {token!r}: non-numeric domain or id") from None
        topic = [p.replace("%", "/") for p in parts[9:12]] if kind != "NN" else ["", "", ""]
        return cls(
            domain,
            parts[2],
            nid,
            eid,
            kind,
            parts[7].replace("%", "/"),
            parts[8].replace("%", "/"),
            *topic,
            parts[12] if kind != "NN" else "",
            parts[6].replace("%", "/"),
        )


def namespace_of(cfg: BusConfig) -> str:
    """The ROS namespace of our nodes, fully qualified."""
    return "/" + cfg.namespace.strip("/")


def topic_name(cfg: BusConfig, topic: str) -> str:
    """A topic of ours, fully qualified ("/hiro/joint_states")."""
    return "/" + "/".join(p for p in (cfg.namespace.strip("/"), topic.strip("/")) if p)


class Node:
    """The graph tokens of one of our processes: its node, publishers and subscriptions.

    Entities are numbered as rmw_zenoh numbers them in a process with one node: the node 0,
    then its endpoints 1, 2, ... in the order they are declared.

    Args:
        session: the process's zenoh session (the tokens live as long as it, or until
            :meth:`undeclare`).
        cfg: the bus (domain, namespace, distro of the type hashes).
        name: the node's name (``driver``, ``controller``, ``recorder``).
    """

    def __init__(self, session: zenoh.Session, cfg: BusConfig, name: str) -> None:
        self.session, self.cfg = session, cfg
        self.zid = str(session.info.zid())
        self.node = Entity(cfg.domain, self.zid, 0, 0, "NN", namespace_of(cfg), name)
        self._tokens = [session.liveliness().declare_token(self.node.token())]
        self._next = 1

    def endpoint(self, kind: Kind, topic: str, msgtype: str | None = None) -> Entity:
        """Declare a publisher (MP) or subscription (MS) token of a topic of our namespace.

        ``msgtype`` defaults to our topic's (TOPIC_TYPES). Returns its entity (its GID).
        """
        msgtype = msgtype or TOPIC_TYPES[topic]
        entity = self.node._replace(
            entity_id=self._next,
            kind=kind,
            topic=topic_name(self.cfg, topic),
            dds_type=dds_type(msgtype),
            type_hash=type_hash_chunk(msgtype, self.cfg.distro),
            qos=qos_chunk(),
        )
        self._next += 1
        self._tokens.append(self.session.liveliness().declare_token(entity.token()))
        return entity

    def undeclare(self) -> None:
        """Undeclare every token: the node leaves the graph."""
        for t in reversed(self._tokens):
            t.undeclare()
        self._tokens.clear()


def graph_key(domain: int) -> str:
    """Every graph token of a ROS domain (the key rmw_zenoh's own graph cache subscribes)."""
    return f"{ADMIN_SPACE}/{domain}/**"


def read_graph(session: zenoh.Session, domain: int, timeout_s: float = 1.0) -> list[Entity]:
    """The entities alive on the bus now, from a liveliness query (malformed tokens skipped)."""
    found = []
    for reply in session.liveliness().get(graph_key(domain), timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            found.append(Entity.parse(str(reply.ok.key_expr)))
        except MalformedMessage:
            continue
    return sorted(found, key=lambda e: (e.namespace, e.node, e.kind, e.topic, e.zid))
