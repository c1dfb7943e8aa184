"""A peer of the gbar nodes written against the `iceoryx2` Python package alone, with the
layouts of python/gbar_shm.py: it is how another lab process reads and feeds the live
analysis through shared memory.

  iox2_peer.py read-events   --prefix P --count N [--timeout S]    JSON lines of gbar/events
  iox2_peer.py read-estimate --prefix P --until-used N [--timeout S]
                             the first estimate (and its likelihood) with n_used >= N, as JSON
  iox2_peer.py publish       --prefix P --csv FILE --run-id R [--wait-readers N]
                             publish the events of an event CSV on gbar/events
  iox2_peer.py create-first  --prefix P [--foreign-type] [--timeout S]
                             create gbar/events before gbar, with iceoryx2's default limits

Exit code 0 on success, 1 on a timeout (with a message on stderr).
"""

import argparse
import csv
import ctypes
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import iceoryx2 as iox2  # noqa: E402

import gbar_shm as shm  # noqa: E402

SURFACES = {"wall": 0, "floor": 1, "ceiling": 2, "disk_upper": 3, "disk_lower": 4}


def node(prefix: str, name: str):
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(prefix)
    return (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(name))
        .config(config)
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )


def events_service(n):
    return (
        n.service_builder(iox2.ServiceName.new(shm.EVENTS_SERVICE))
        .publish_subscribe(shm.AnnihilationEvent)
        .history_size(shm.EVENTS_HISTORY)
        .subscriber_max_buffer_size(shm.EVENTS_SUBSCRIBER_BUFFER)
        .max_subscribers(shm.EVENTS_MAX_SUBSCRIBERS)
        .max_publishers(shm.EVENTS_MAX_PUBLISHERS)
        .max_nodes(shm.MAX_NODES)
        .enable_safe_overflow(False)
        .open_or_create()
    )


def event_service(n, name):
    return (
        n.service_builder(iox2.ServiceName.new(name))
        .event()
        .max_notifiers(2 * max(shm.EVENTS_MAX_PUBLISHERS, shm.STATE_MAX_PUBLISHERS))
        .max_listeners(2 * max(shm.EVENTS_MAX_SUBSCRIBERS, shm.STATE_MAX_SUBSCRIBERS))
        .max_nodes(shm.MAX_NODES)
        .open_or_create()
    )


def state_service(n, name, payload, header=None):
    b = n.service_builder(iox2.ServiceName.new(name)).publish_subscribe(payload)
    if header is not None:
        b = b.user_header(header)
    return (
        b.history_size(shm.STATE_HISTORY)
        .subscriber_max_buffer_size(shm.STATE_SUBSCRIBER_BUFFER)
        .max_subscribers(shm.STATE_MAX_SUBSCRIBERS)
        .max_publishers(shm.STATE_MAX_PUBLISHERS)
        .max_nodes(shm.MAX_NODES)
        .open_or_create()
    )


def run_info_service(n):
    return (
        n.service_builder(iox2.ServiceName.new(shm.RUN_INFO_SERVICE))
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .user_header(shm.RunInfoHeader)
        .history_size(shm.RUN_INFO_HISTORY)
        .subscriber_max_buffer_size(shm.RUN_INFO_SUBSCRIBER_BUFFER)
        .max_subscribers(shm.EVENTS_MAX_SUBSCRIBERS)
        .max_publishers(shm.EVENTS_MAX_PUBLISHERS)
        .max_nodes(shm.MAX_NODES)
        .open_or_create()
    )


def send_run_info(pub, run_id: int, config_toml: bytes, ended: bool, n_events: int) -> None:
    """RunInfo on gbar/run_info: the run's announcement (ended False) or its end."""
    sample = pub.loan_slice_uninit(len(config_toml))
    header = shm.RunInfoHeader(
        stamp_ns=time.time_ns(), run_id=run_id, ended=int(ended), interrupted=0, n_events=n_events
    )
    ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), ctypes.sizeof(header))
    ctypes.memmove(sample.payload_ptr, config_toml, len(config_toml))
    sample.assume_init().send()


def struct_dict(s) -> dict:
    """The struct's fields, NaN as None (JSON has no NaN: null, as the Rust side reads it)."""
    def value(v):
        return None if isinstance(v, float) and math.isnan(v) else v

    return {name: value(getattr(s, name)) for name, _ in s._fields_ if not name.startswith("_")}


def read_events(a) -> int:
    n = node(a.prefix, "py_event_reader")
    sub = events_service(n).subscriber_builder().buffer_size(shm.EVENTS_SUBSCRIBER_BUFFER).create()
    listener = event_service(n, shm.EVENTS_SERVICE).listener_builder().create()
    got = 0
    deadline = time.monotonic() + a.timeout
    print("ready", file=sys.stderr, flush=True)
    while got < a.count:
        sample = sub.receive()
        if sample is None:
            if time.monotonic() > deadline:
                print(f"timeout after {got} of {a.count} events", file=sys.stderr)
                return 1
            listener.timed_wait(iox2.Duration.from_millis(20))
            continue
        print(json.dumps(struct_dict(sample.payload().contents)), flush=True)
        got += 1
    return 0


def read_estimate(a) -> int:
    n = node(a.prefix, "py_estimate_reader")
    est = state_service(n, shm.ESTIMATE_SERVICE, shm.GravityEstimate).subscriber_builder().create()
    lik = (
        state_service(n, shm.LIKELIHOOD_SERVICE, iox2.Slice[ctypes.c_double], shm.LikelihoodHeader)
        .subscriber_builder()
        .create()
    )
    listener = event_service(n, shm.ESTIMATE_SERVICE).listener_builder().create()
    deadline = time.monotonic() + a.timeout
    last_likelihood = None
    print("ready", file=sys.stderr, flush=True)
    while True:
        while True:
            s = lik.receive()
            if s is None:
                break
            h = s.user_header().contents
            # The slice's len() counts bytes in iceoryx2 0.10: use the element count.
            count = s.header.number_of_elements
            values = ctypes.cast(s.payload_ptr, ctypes.POINTER(ctypes.c_double * count)).contents
            last_likelihood = dict(struct_dict(h), likelihood=list(values))
        s = est.receive()
        if s is not None:
            e = struct_dict(s.payload().contents)
            if e["n_used"] >= a.until_used:
                print(json.dumps({"estimate": e, "likelihood": last_likelihood}), flush=True)
                return 0
            continue
        if time.monotonic() > deadline:
            print(f"timeout: no estimate with n_used >= {a.until_used}", file=sys.stderr)
            return 1
        listener.timed_wait(iox2.Duration.from_millis(20))


def publish(a) -> int:
    n = node(a.prefix, "py_event_publisher")
    service = events_service(n)
    pub = service.publisher_builder().backpressure_strategy(iox2.BackpressureStrategy.RetryUntilDelivered).create()
    notifier = event_service(n, shm.EVENTS_SERVICE).notifier_builder().create()
    deadline = time.monotonic() + a.timeout
    while service.dynamic_config.number_of_subscribers < a.wait_readers:
        if time.monotonic() > deadline:
            print("timeout waiting for readers", file=sys.stderr)
            return 1
        time.sleep(0.01)
    with open(a.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    # With --config, the run is announced and ended on gbar/run_info, so the estimator knows
    # how many events it has (without, it ends the run "open": not known whole).
    run_info = None
    if a.config:
        with open(a.config, "rb") as f:
            config_toml = f.read()
        run_info = (
            run_info_service(n).publisher_builder().initial_max_slice_len(max(4096, len(config_toml))).create()
        )
        send_run_info(run_info, a.run_id, config_toml, False, 0)
    for i, row in enumerate(rows):
        e = shm.AnnihilationEvent(
            stamp_ns=time.time_ns(),
            run_id=a.run_id,
            surface=SURFACES[row["surface"]],
            event_id=i,
            x_m=float(row["x_m"]),
            y_m=float(row["y_m"]),
            z_m=float(row["z_m"]),
            t_s=float(row["t_s"]),
        )
        pub.send_copy(e)
        if i % 64 == 63:
            notifier.notify()
    if run_info is not None:
        send_run_info(run_info, a.run_id, config_toml, True, len(rows))
    notifier.notify()
    # Stay until the readers have connected to this publisher (they do when they next receive).
    time.sleep(0.5)
    pub.update_connections()
    if run_info is not None:
        run_info.update_connections()
    notifier.notify()
    print(f"published {len(rows)}", file=sys.stderr)
    return 0


class ForeignEvent(ctypes.Structure):
    """The layout of gbar::AnnihilationEvent under the name a binding derives by itself."""

    _fields_ = shm.AnnihilationEvent._fields_


def create_first(a) -> int:
    """A lab peer that opens gbar/events before gbar does, as a newcomer writes it: iceoryx2's
    default limits, and (with --foreign-type) the type under a name of its own. Holds the
    service for --timeout seconds."""
    n = node(a.prefix, "py_first_creator")
    payload = ForeignEvent if a.foreign_type else shm.AnnihilationEvent
    service = n.service_builder(iox2.ServiceName.new(shm.EVENTS_SERVICE)).publish_subscribe(payload).open_or_create()
    print("created", flush=True)
    time.sleep(a.timeout)
    del service
    return 0


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["read-events", "read-estimate", "publish", "create-first"])
    p.add_argument("--foreign-type", action="store_true")
    p.add_argument("--prefix", required=True)
    p.add_argument("--count", type=int, default=1)
    p.add_argument("--until-used", type=int, default=1)
    p.add_argument("--csv")
    p.add_argument("--config", help="the run's configuration (TOML), announced on gbar/run_info")
    p.add_argument("--run-id", type=int, default=1)
    p.add_argument("--wait-readers", type=int, default=0)
    p.add_argument("--timeout", type=float, default=30.0)
    a = p.parse_args()
    modes = {"read-events": read_events, "read-estimate": read_estimate, "publish": publish, "create-first": create_first}
    return modes[a.mode](a)


if __name__ == "__main__":
    sys.exit(main())
