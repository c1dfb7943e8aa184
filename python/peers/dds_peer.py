"""A ROS 2-compatible peer of the gbar nodes written with the `cyclonedds` Python package (Eclipse
Cyclone DDS, the default middleware of several ROS 2 releases): it uses only the ROS 2 naming
conventions (topic rt/gbar/estimate, type gbar_msgs::msg::dds_::GravityEstimate_) and the
fields of msg/*.msg, as an rclpy node would see them.

  dds_peer.py read-estimate --domain D --until-used N [--timeout S]
        the first GravityEstimate with n_used >= N and the Likelihood of that n_used, as JSON
  dds_peer.py read-rosout --domain D --until TEXT [--timeout S]
        the /rosout lines (rcl_interfaces/msg/Log) as JSON, until one contains TEXT
  dds_peer.py late-estimates --domain D [--timeout S]
        every GravityEstimate a late transient-local keep-all reader is sent within S seconds, as
        JSON {count, last}: a keep-last 1 writer sends one (the latest)
  dds_peer.py graph --domain D --node NAME [--namespace NS] [--min-writers N] [--min-readers N]
                    [--writes TOPIC,...] [--reads TOPIC,...]
        what `ros2 node info` and `ros2 topic info -v` are built from: the nodes of
        ros_discovery_info (rmw_dds_common/msg/ParticipantEntitiesInfo) and the DDS endpoints
        (DCPSPublication / DCPSSubscription with their USER_DATA, where the type hash is), as
        JSON, once node NAME lists N writers and N readers that discovery knows, among them
        writers and readers of the named topics (or at timeout)
  dds_peer.py publish --domain D --csv FILE --run-id R [--wait-readers N] [--garbage K]
        publish the events of an event CSV on /gbar/events (reliable, keep-last 4096); with
        --garbage K, first write K samples of random bytes of another type on the same topic

Cyclone DDS is confined to loopback by the configuration below (interface lo, no multicast,
unicast discovery of 127.0.0.1), which is also what finds RustDDS participants reliably.
"""

import argparse
import csv
import json
import math
import os
import sys
import time
from dataclasses import dataclass

LOOPBACK_CONFIG = """<CycloneDDS><Domain id="any"><General>
<Interfaces><NetworkInterface name="lo"/></Interfaces>
<AllowMulticast>false</AllowMulticast></General>
<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>"""
os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK_CONFIG)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32, uint64  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

SURFACES = {"wall": 0, "floor": 1, "ceiling": 2, "disk_upper": 3, "disk_lower": 4}


@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class AnnihilationEvent_(IdlStruct, typename="gbar_msgs::msg::dds_::AnnihilationEvent_"):
    stamp: Time_
    run_id: uint32
    event_id: uint64
    x_m: float64
    y_m: float64
    z_m: float64
    t_s: float64
    surface: uint8


@dataclass
class GravityEstimate_(IdlStruct, typename="gbar_msgs::msg::dds_::GravityEstimate_"):
    stamp: Time_
    run_id: uint32
    n_received: uint64
    n_used: uint64
    n_rejected: uint64
    n_duplicate: uint64
    n_conflicting: uint64
    n_missing: uint64
    run_ended: bool
    n_run_events: uint64
    truncated: bool
    g_mean_m_s2: float64
    g_std_m_s2: float64
    g_mle_m_s2: float64
    ci68_low_m_s2: float64
    ci68_high_m_s2: float64
    ci95_low_m_s2: float64
    ci95_high_m_s2: float64
    p_g_negative: float64
    sign_prior_limit_m_s2: float64
    target_rel_precision: float64
    events_to_target: float64
    nuisance_count: uint8
    nuisance_at_prior_limit: bool
    nuisance_ci68_width_ratio: float64
    nuisance_coarse: bool


@dataclass
class Likelihood_(IdlStruct, typename="gbar_msgs::msg::dds_::Likelihood_"):
    stamp: Time_
    run_id: uint32
    n_used: uint64
    g_first_m_s2: float64
    g_step_m_s2: float64
    likelihood: sequence[float64]


@dataclass
class RunInfo_(IdlStruct, typename="gbar_msgs::msg::dds_::RunInfo_"):
    stamp: Time_
    run_id: uint32
    config_toml: str
    ended: bool
    n_events: uint64
    interrupted: bool


@dataclass
class Gid_(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    # Iron and later: the 16 bytes of the DDS GUID.
    data: array[uint8, 16]


@dataclass
class NodeEntitiesInfo_(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str
    node_name: str
    reader_gid_seq: sequence[Gid_]
    writer_gid_seq: sequence[Gid_]


@dataclass
class ParticipantEntitiesInfo_(IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid_
    node_entities_info_seq: sequence[NodeEntitiesInfo_]


def placeholder_type(dds_name: str):
    """A type that only carries `dds_name`: enough to match (by name) an endpoint of a ROS 2
    type this peer never reads or writes (services, /clock, /parameter_events)."""
    return type(dds_name, (IdlStruct,), {"__annotations__": {"placeholder": uint8}}, typename=dds_name)


# The parameter services every node has (ros2-client's, as rclcpp's), and ros2-client's other
# topics: for `graph --standard`.
PARAMETER_SERVICES = [
    ("describe_parameters", "DescribeParameters"),
    ("get_parameter_types", "GetParameterTypes"),
    ("get_parameters", "GetParameters"),
    ("list_parameters", "ListParameters"),
    ("set_parameters", "SetParameters"),
    ("set_parameters_atomically", "SetParametersAtomically"),
]
# ~/get_type_description (type_description_interfaces/srv/GetTypeDescription).
TYPE_DESCRIPTION_SERVICE = ("get_type_description", "type_description_interfaces", "GetTypeDescription")


@dataclass
class Garbage_(IdlStruct, typename="gbar_msgs::msg::dds_::AnnihilationEvent_"):
    """Same type name, wrong content: what a confused or hostile writer might send."""

    junk: sequence[uint8]


# ROS 2 QoS of gbar: events reliable keep-last 4096; state topics reliable, transient local,
# keep-last 1. XCDR1 (plain CDR) is the representation ROS 2 uses.
XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)
EVENTS_QOS = Qos(Policy.Reliability.Reliable(duration(seconds=10)), Policy.History.KeepLast(4096), Policy.Durability.Volatile, XCDR1)
STATE_QOS = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(1), Policy.Durability.TransientLocal, XCDR1)
# ROS 2's /rosout reader: reliable, volatile (matches the transient-local writers too), keep-last 1000.
ROSOUT_QOS = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile, Policy.History.KeepLast(1000), XCDR1)


def to_dict(m) -> dict:
    """The message's fields, NaN as None (JSON has no NaN: null, as the Rust side reads it)."""
    d = {k: getattr(m, k) for k in m.__dataclass_fields__}
    d = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in d.items()}
    if "stamp" in d:
        d["stamp"] = {"sec": m.stamp.sec, "nanosec": m.stamp.nanosec}
    if "likelihood" in d:
        d["likelihood"] = list(m.likelihood)
    return d


@dataclass
class Log_(IdlStruct, typename="rcl_interfaces::msg::dds_::Log_"):
    stamp: Time_
    level: uint8
    name: str
    msg: str
    file: str
    function: str
    line: uint32


def read_rosout(a) -> int:
    """Print each /rosout line as JSON until one contains --until (exit 0) or the timeout."""
    dp = DomainParticipant(a.domain)
    r = DataReader(dp, Topic(dp, "rt/rosout", Log_, qos=ROSOUT_QOS), qos=ROSOUT_QOS)
    deadline = time.monotonic() + a.timeout
    print("ready", file=sys.stderr, flush=True)
    while time.monotonic() < deadline:
        for m in r.take(N=64):
            print(json.dumps({"name": m.name, "level": m.level, "msg": m.msg, "sec": m.stamp.sec}), flush=True)
            if a.until in m.msg:
                return 0
        time.sleep(0.01)
    print(f"timeout: no /rosout line containing {a.until!r}", file=sys.stderr)
    return 1


def read_estimate(a) -> int:
    dp = DomainParticipant(a.domain)
    # gbar's topics, or where `--ros-args -r` remapped them (`--topic-ns /lab_a`: rt/lab_a/estimate).
    ns = a.topic_ns.rstrip("/")
    est = DataReader(dp, Topic(dp, f"rt{ns}/estimate", GravityEstimate_, qos=STATE_QOS), qos=STATE_QOS)
    lik = DataReader(dp, Topic(dp, f"rt{ns}/likelihood", Likelihood_, qos=STATE_QOS), qos=STATE_QOS)
    deadline = time.monotonic() + a.timeout
    likelihoods = {}
    found = None
    print("ready", file=sys.stderr, flush=True)
    while time.monotonic() < deadline:
        for m in lik.take(N=64):
            likelihoods[m.n_used] = to_dict(m)
        if found is None:
            for m in est.take(N=64):
                if m.n_used >= a.until_used:
                    found = to_dict(m)
                    break
        if found is not None and found["n_used"] in likelihoods:
            print(json.dumps({"estimate": found, "likelihood": likelihoods[found["n_used"]]}), flush=True)
            return 0
        time.sleep(0.01)
    print(f"timeout: no estimate with n_used >= {a.until_used} (likelihoods seen: {sorted(likelihoods)[-3:]})", file=sys.stderr)
    return 1


def graph(a) -> int:
    """The ROS graph as rmw builds it: the nodes from ros_discovery_info, the endpoints from
    discovery. (The endpoints are read as matched endpoints of readers and writers of gbar's
    topics: cyclonedds 11's Python builtin-topic readers crash.)"""
    dp = DomainParticipant(a.domain)
    # ros_discovery_info is a keyless topic: every participant's writer updates the same single
    # instance. With a keep-last-1 reader, one participant's entry replaces another's before it
    # is taken (seen in a Cyclone trace: the source's entry delivered, then the monitor's 2 ms
    # later, the source never read), so the reader keeps all; each writer keeps its last.
    info_qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll, Policy.Durability.TransientLocal, XCDR1)
    info = DataReader(dp, Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo_, qos=info_qos), qos=info_qos)
    # A best-effort volatile reader matches every writer; a reliable transient-local writer
    # every reader. Only the topics gbar's nodes read get a writer (nothing is written).
    any_reader = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, XCDR1)
    any_writer = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.TransientLocal, Policy.History.KeepLast(1), XCDR1)
    readers, writers = [info], []
    topics = [
        ("rt/gbar/events", AnnihilationEvent_, True),
        ("rt/gbar/run_info", RunInfo_, True),
        ("rt/gbar/estimate", GravityEstimate_, False),
        ("rt/gbar/likelihood", Likelihood_, False),
        ("rt/rosout", Log_, False),
    ]
    if a.standard:
        # The endpoints ros2-client gives every node: the parameter services (gbar's node reads
        # the requests, writes the replies), /parameter_events (written) and /clock (read).
        fqn = f"{a.namespace.rstrip('/')}/{a.node}"
        topics.append(("rt/parameter_events", placeholder_type("rcl_interfaces::msg::dds_::ParameterEvent_"), False))
        topics.append(("rt/clock", placeholder_type("rosgraph_msgs::msg::dds_::Clock_"), True))
        services = [(service, "rcl_interfaces", srv) for service, srv in PARAMETER_SERVICES] + [TYPE_DESCRIPTION_SERVICE]
        for service, pkg, srv in services:
            topics.append((f"rq{fqn}/{service}Request", placeholder_type(f"{pkg}::srv::dds_::{srv}_Request_"), True))
            topics.append((f"rr{fqn}/{service}Reply", placeholder_type(f"{pkg}::srv::dds_::{srv}_Response_"), False))
    for name, ty, read_by_gbar in topics:
        t = Topic(dp, name, ty)
        readers.append(DataReader(dp, t, qos=any_reader))
        if read_by_gbar:
            writers.append(DataWriter(dp, t, qos=any_writer))
    participants = {}
    endpoints = {"publications": {}, "subscriptions": {}}

    def hexgid(g) -> str:
        return bytes(g.data).hex()

    def endpoint(e) -> dict:
        ud = e.qos[Policy.Userdata].data if Policy.Userdata in e.qos else b""
        return {"topic": e.topic_name, "type": e.type_name, "participant": e.participant_key.bytes.hex(), "user_data": ud.decode(errors="replace")}

    def matched(get) -> list:
        # cyclonedds 11 sizes its buffer from the matched count, then fills it: an endpoint
        # matched in between raises IndexError. Try again on the next round.
        try:
            return get()
        except IndexError:
            return []

    def node():
        for p in participants.values():
            for n in p["nodes"]:
                if n["name"] == a.node and n["namespace"] == a.namespace:
                    return n
        return None

    def done() -> bool:
        n = node()
        if n is None:
            return False
        w = [g for g in n["writers"] if g in endpoints["publications"]]
        r = [g for g in n["readers"] if g in endpoints["subscriptions"]]
        # Counts alone are not enough: ros_discovery_info's writer counts as one, and the
        # endpoints are discovered in any order; the named topics must be among them.
        w_topics = {endpoints["publications"][g]["topic"] for g in w}
        r_topics = {endpoints["subscriptions"][g]["topic"] for g in r}
        return (
            len(w) >= a.min_writers
            and len(r) >= a.min_readers
            and set(filter(None, a.writes.split(","))) <= w_topics
            and set(filter(None, a.reads.split(","))) <= r_topics
        )

    deadline = time.monotonic() + a.timeout
    print("ready", file=sys.stderr, flush=True)
    while True:
        for m in info.take(N=64):
            participants[hexgid(m.gid)] = {
                "nodes": [
                    {"namespace": n.node_namespace, "name": n.node_name, "readers": [hexgid(g) for g in n.reader_gid_seq], "writers": [hexgid(g) for g in n.writer_gid_seq]}
                    for n in m.node_entities_info_seq
                ]
            }
        for r in readers:
            for h in matched(r.get_matched_publications):
                e = r.get_matched_publication_data(h)
                if e is not None:
                    endpoints["publications"][e.key.bytes.hex()] = endpoint(e)
        for w in writers:
            for h in matched(w.get_matched_subscriptions):
                e = w.get_matched_subscription_data(h)
                if e is not None:
                    endpoints["subscriptions"][e.key.bytes.hex()] = endpoint(e)
        if done() or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    print(json.dumps({"node": node(), "participants": participants, **endpoints}), flush=True)
    return 0 if done() else 1


@dataclass
class TdFieldType_(IdlStruct, typename="type_description_interfaces::msg::dds_::FieldType_"):
    type_id: uint8
    capacity: uint64
    string_capacity: uint64
    nested_type_name: str


@dataclass
class TdField_(IdlStruct, typename="type_description_interfaces::msg::dds_::Field_"):
    name: str
    type: TdFieldType_
    default_value: str


@dataclass
class TdIndividual_(IdlStruct, typename="type_description_interfaces::msg::dds_::IndividualTypeDescription_"):
    type_name: str
    fields: sequence[TdField_]


@dataclass
class TdDescription_(IdlStruct, typename="type_description_interfaces::msg::dds_::TypeDescription_"):
    type_description: TdIndividual_
    referenced_type_descriptions: sequence[TdIndividual_]


@dataclass
class TdSource_(IdlStruct, typename="type_description_interfaces::msg::dds_::TypeSource_"):
    type_name: str
    encoding: str
    raw_file_contents: str


@dataclass
class TdKeyValue_(IdlStruct, typename="type_description_interfaces::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class GetTypeDescriptionRequest_(IdlStruct, typename="type_description_interfaces::srv::dds_::GetTypeDescription_Request_"):
    type_name: str
    type_hash: str
    include_type_sources: bool


@dataclass
class GetTypeDescriptionResponse_(IdlStruct, typename="type_description_interfaces::srv::dds_::GetTypeDescription_Response_"):
    successful: bool
    failure_reason: str
    type_description: TdDescription_
    type_sources: sequence[TdSource_]
    extra_information: sequence[TdKeyValue_]


def rihs01(description: TdDescription_) -> str:
    """The REP-2011 hash of a served description, computed here as rosidl computes it (the
    default values left out), independently of gbar's code."""
    import hashlib

    def individual(d):
        return {"type_name": d.type_name, "fields": [
            {"name": f.name, "type": {"type_id": f.type.type_id, "capacity": f.type.capacity,
                                      "string_capacity": f.type.string_capacity, "nested_type_name": f.type.nested_type_name}}
            for f in d.fields]}
    full = {"type_description": individual(description.type_description),
            "referenced_type_descriptions": [individual(d) for d in description.referenced_type_descriptions]}
    text = json.dumps(full, ensure_ascii=True, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


def type_description(a) -> int:
    """Ask node `--node` for the description of each `--types` entry (TYPE or TYPE@HASH) over
    ~/get_type_description, as a tool would; print one JSON line per answer."""
    dp = DomainParticipant(a.domain)
    fqn = f"{a.namespace.rstrip('/')}/{a.node}"
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile, Policy.History.KeepLast(10), XCDR1)
    w = DataWriter(dp, Topic(dp, f"rq{fqn}/get_type_descriptionRequest", GetTypeDescriptionRequest_, qos=qos), qos=qos)
    r = DataReader(dp, Topic(dp, f"rr{fqn}/get_type_descriptionReply", GetTypeDescriptionResponse_, qos=qos), qos=qos)
    deadline = time.monotonic() + a.timeout
    while not (w.get_matched_subscriptions() and r.get_matched_publications()):
        if time.monotonic() > deadline:
            print("timeout: the service was not found", file=sys.stderr)
            return 1
        time.sleep(0.05)
    time.sleep(0.5)  # the server's writer matched us too (discovery of each side is separate)
    for spec in a.types.split(","):
        name, _, hash_ = spec.partition("@")
        w.write(GetTypeDescriptionRequest_(type_name=name, type_hash=hash_, include_type_sources=True))
        answer = None
        while answer is None and time.monotonic() < deadline:
            for m in r.take(N=1):
                answer = m
            time.sleep(0.02)
        if answer is None:
            print(f"timeout: no answer for {name}", file=sys.stderr)
            return 1
        print(json.dumps({
            "type_name": name,
            "successful": answer.successful,
            "failure_reason": answer.failure_reason,
            "described": answer.type_description.type_description.type_name,
            "hash": rihs01(answer.type_description) if answer.successful else "",
            "referenced": [d.type_name for d in answer.type_description.referenced_type_descriptions],
            "sources": {s.type_name: s.raw_file_contents for s in answer.type_sources},
        }), flush=True)
    return 0


def late_estimates(a) -> int:
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll, Policy.Durability.TransientLocal, XCDR1)
    dp = DomainParticipant(a.domain)
    r = DataReader(dp, Topic(dp, "rt/gbar/estimate", GravityEstimate_, qos=qos), qos=qos)
    deadline = time.monotonic() + a.timeout
    got = []
    while time.monotonic() < deadline:
        got.extend(r.take(N=4096))
        time.sleep(0.05)
    print(json.dumps({"count": len(got), "last": to_dict(got[-1]) if got else None}), flush=True)
    return 0


def publish(a) -> int:
    dp = DomainParticipant(a.domain)
    topic = Topic(dp, "rt/gbar/events", AnnihilationEvent_, qos=EVENTS_QOS)
    w = DataWriter(dp, topic, qos=EVENTS_QOS)
    deadline = time.monotonic() + a.timeout
    while w.get_matched_subscriptions() is not None and len(w.get_matched_subscriptions()) < a.wait_readers:
        if time.monotonic() > deadline:
            print("timeout waiting for readers", file=sys.stderr)
            return 1
        time.sleep(0.01)
    if a.garbage:
        gtopic = Topic(dp, "rt/gbar/events", Garbage_, qos=EVENTS_QOS)
        gw = DataWriter(dp, gtopic, qos=EVENTS_QOS)
        for k in range(a.garbage):
            gw.write(Garbage_(junk=list(os.urandom(1 + k % 90))))
    with open(a.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    for i, row in enumerate(rows):
        ns = time.time_ns()
        w.write(
            AnnihilationEvent_(
                stamp=Time_(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                run_id=a.run_id,
                event_id=i,
                x_m=float(row["x_m"]),
                y_m=float(row["y_m"]),
                z_m=float(row["z_m"]),
                t_s=float(row["t_s"]),
                surface=SURFACES[row["surface"]],
            )
        )
    w.wait_for_acks(duration(seconds=10))
    print(f"published {len(rows)}", file=sys.stderr)
    return 0


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["read-estimate", "publish", "read-rosout", "graph", "late-estimates", "type-description"])
    p.add_argument("--types", default="", help="type-description: TYPE[@HASH],...")
    p.add_argument("--node", default="")
    p.add_argument("--standard", action="store_true", help="graph: also the parameter services, /parameter_events and /clock")
    p.add_argument("--topic-ns", default="/gbar", help="read-estimate: the namespace of the estimate and likelihood topics")
    p.add_argument("--namespace", default="/")
    p.add_argument("--min-writers", type=int, default=1)
    p.add_argument("--min-readers", type=int, default=0)
    p.add_argument("--writes", default="", help="graph: TOPIC,... the node must be seen writing")
    p.add_argument("--reads", default="", help="graph: TOPIC,... the node must be seen reading")
    p.add_argument("--until", default="")
    p.add_argument("--domain", type=int, required=True)
    p.add_argument("--until-used", type=int, default=1)
    p.add_argument("--csv")
    p.add_argument("--run-id", type=int, default=1)
    p.add_argument("--wait-readers", type=int, default=0)
    p.add_argument("--garbage", type=int, default=0)
    p.add_argument("--timeout", type=float, default=30.0)
    a = p.parse_args()
    modes = {"read-estimate": read_estimate, "publish": publish, "read-rosout": read_rosout, "graph": graph, "late-estimates": late_estimates,
             "type-description": type_description}
    return modes[a.mode](a)


if __name__ == "__main__":
    sys.exit(main())
