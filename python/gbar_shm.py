"""The shared-memory layouts of gbar (iceoryx2 services gbar/events, gbar/estimate,
gbar/likelihood) as Python ctypes structures, for the `iceoryx2` Python package.

They mirror `crates/gbar-transport/src/iox2.rs` and `msg/include/gbar_shm.h`; the test suite checks the
offsets of all three against each other (tests/gbar/live.rs).
"""

import ctypes

SURFACE_WALL = 0
SURFACE_FLOOR = 1
SURFACE_CEILING = 2
SURFACE_DISK_UPPER = 3
SURFACE_DISK_LOWER = 4

EVENTS_SERVICE = "gbar/events"
ESTIMATE_SERVICE = "gbar/estimate"
LIKELIHOOD_SERVICE = "gbar/likelihood"
RUN_INFO_SERVICE = "gbar/run_info"

# Service limits (must equal those the Rust nodes create the services with).
EVENTS_HISTORY = 4096
EVENTS_SUBSCRIBER_BUFFER = 4096
EVENTS_MAX_SUBSCRIBERS = 8
EVENTS_MAX_PUBLISHERS = 4
STATE_HISTORY = 1
STATE_SUBSCRIBER_BUFFER = 4
STATE_MAX_SUBSCRIBERS = 16
STATE_MAX_PUBLISHERS = 1
RUN_INFO_HISTORY = 1
RUN_INFO_SUBSCRIBER_BUFFER = 4
MAX_NODES = 32


class AnnihilationEvent(ctypes.Structure):
    """gbar::AnnihilationEvent, 56 bytes."""

    _fields_ = [
        ("stamp_ns", ctypes.c_int64),
        ("run_id", ctypes.c_uint32),
        ("surface", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 3),
        ("event_id", ctypes.c_uint64),
        ("x_m", ctypes.c_double),
        ("y_m", ctypes.c_double),
        ("z_m", ctypes.c_double),
        ("t_s", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "gbar::AnnihilationEvent"


class GravityEstimate(ctypes.Structure):
    """gbar::GravityEstimate, 176 bytes. The estimate is that of the whole run only when
    run_ended is 1 and n_missing and n_conflicting are 0; NaN before any event is used."""

    _fields_ = [
        ("stamp_ns", ctypes.c_int64),
        ("run_id", ctypes.c_uint32),
        ("run_ended", ctypes.c_uint8),
        ("truncated", ctypes.c_uint8),
        ("nuisance_count", ctypes.c_uint8),
        ("nuisance_at_prior_limit", ctypes.c_uint8),
        ("n_received", ctypes.c_uint64),
        ("n_used", ctypes.c_uint64),
        ("n_rejected", ctypes.c_uint64),
        ("n_duplicate", ctypes.c_uint64),
        ("n_conflicting", ctypes.c_uint64),
        ("n_missing", ctypes.c_uint64),
        ("n_run_events", ctypes.c_uint64),
        ("g_mean_m_s2", ctypes.c_double),
        ("g_std_m_s2", ctypes.c_double),
        ("g_mle_m_s2", ctypes.c_double),
        ("ci68_low_m_s2", ctypes.c_double),
        ("ci68_high_m_s2", ctypes.c_double),
        ("ci95_low_m_s2", ctypes.c_double),
        ("ci95_high_m_s2", ctypes.c_double),
        ("p_g_negative", ctypes.c_double),
        ("sign_prior_limit_m_s2", ctypes.c_double),
        ("target_rel_precision", ctypes.c_double),
        ("events_to_target", ctypes.c_double),
        ("nuisance_ci68_width_ratio", ctypes.c_double),
        ("nuisance_coarse", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 7),
    ]

    @staticmethod
    def type_name() -> str:
        return "gbar::GravityEstimate"


class LikelihoodHeader(ctypes.Structure):
    """gbar::LikelihoodHeader, 40 bytes: the user header of gbar/likelihood, whose payload is
    a slice of doubles (the normalised likelihood on g_first + k g_step)."""

    _fields_ = [
        ("stamp_ns", ctypes.c_int64),
        ("run_id", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
        ("n_used", ctypes.c_uint64),
        ("g_first_m_s2", ctypes.c_double),
        ("g_step_m_s2", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "gbar::LikelihoodHeader"


class RunInfoHeader(ctypes.Structure):
    """gbar::RunInfoHeader, 24 bytes: the user header of gbar/run_info, whose payload is the
    run's configuration (TOML, UTF-8 bytes). Sent before the run's first event (ended 0) and
    after its last (ended 1, n_events: the run's ids are 0 .. n_events-1)."""

    _fields_ = [
        ("stamp_ns", ctypes.c_int64),
        ("run_id", ctypes.c_uint32),
        ("ended", ctypes.c_uint8),
        ("interrupted", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 2),
        ("n_events", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "gbar::RunInfoHeader"


def layout(cls) -> dict:
    """{field: [offset, size]} and the total size, for the layout checks."""
    out = {name: [getattr(cls, name).offset, getattr(cls, name).size] for name, _ in cls._fields_}
    out["__size__"] = [ctypes.sizeof(cls), 0]
    return out
