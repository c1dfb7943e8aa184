/* The shared-memory interface of gbar for C and C++ peers: the iceoryx2 services gbar/events,
 * gbar/estimate, gbar/likelihood and gbar/run_info, their payload layouts, the type names and
 * the service limits a peer must open them with, and the default prefix. They mirror
 * crates/gbar-transport/src/iox2.rs and python/gbar_shm.py; the test suite compiles this header
 * as C and as C++ and checks every offset, name and limit against the Rust side.
 *
 * A peer opens a service with:
 *  - the prefix of gbar's configuration (`[transport] iox2_prefix`, GBAR_IOX2_DEFAULT_PREFIX by
 *    default) as its iceoryx2 `global.prefix`: with iceoryx2's default prefix it sees no gbar
 *    service (DoesNotExist);
 *  - the payload (and user header) type names below: in C++ the structs carry IOX2_TYPE_NAME,
 *    in C pass GBAR_*_TYPE_NAME with sizeof and alignof to the builder's type details; a name
 *    the binding derives by itself does not match (IncompatibleTypes);
 *  - the limits below (history, buffers, publishers, subscribers, nodes): a service created by
 *    a peer with other limits, before gbar, makes gbar fail
 *    (e.g. DoesNotSupportRequestedAmountOfPublishers). Only open; let gbar create.
 */
#ifndef GBAR_SHM_H
#define GBAR_SHM_H

#include <stdint.h>

/* The default iceoryx2 prefix of gbar's services ([transport] iox2_prefix). */
#define GBAR_IOX2_DEFAULT_PREFIX "gbar_"

/* Service names (publish-subscribe; gbar/events, gbar/estimate and gbar/likelihood also have an
 * event service of the same name, notified after each publication; gbar/run_info's readers are
 * woken through that of gbar/events). */
#define GBAR_EVENTS_SERVICE "gbar/events"
#define GBAR_ESTIMATE_SERVICE "gbar/estimate"
#define GBAR_LIKELIHOOD_SERVICE "gbar/likelihood"
#define GBAR_RUN_INFO_SERVICE "gbar/run_info"

/* Type names of the payloads and user headers. */
#define GBAR_ANNIHILATION_EVENT_TYPE_NAME "gbar::AnnihilationEvent"
#define GBAR_GRAVITY_ESTIMATE_TYPE_NAME "gbar::GravityEstimate"
#define GBAR_LIKELIHOOD_HEADER_TYPE_NAME "gbar::LikelihoodHeader"
#define GBAR_RUN_INFO_HEADER_TYPE_NAME "gbar::RunInfoHeader"
/* The element type names of the two slice payloads (double, uint8_t). */
#define GBAR_LIKELIHOOD_PAYLOAD_TYPE_NAME "f64"
#define GBAR_RUN_INFO_PAYLOAD_TYPE_NAME "u8"

/* Service limits. gbar/events never drops: no safe overflow, a full queue blocks the publisher. */
#define GBAR_EVENTS_HISTORY 4096
#define GBAR_EVENTS_SUBSCRIBER_BUFFER 4096
#define GBAR_EVENTS_MAX_SUBSCRIBERS 8
#define GBAR_EVENTS_MAX_PUBLISHERS 4
/* gbar/estimate, gbar/likelihood: the latest value (safe overflow), one publisher (the estimator). */
#define GBAR_STATE_HISTORY 1
#define GBAR_STATE_SUBSCRIBER_BUFFER 4
#define GBAR_STATE_MAX_SUBSCRIBERS 16
#define GBAR_STATE_MAX_PUBLISHERS 1
/* gbar/run_info: publishers and subscribers as gbar/events, safe overflow. */
#define GBAR_RUN_INFO_HISTORY 1
#define GBAR_RUN_INFO_SUBSCRIBER_BUFFER 4
#define GBAR_RUN_INFO_MAX_SUBSCRIBERS GBAR_EVENTS_MAX_SUBSCRIBERS
#define GBAR_RUN_INFO_MAX_PUBLISHERS GBAR_EVENTS_MAX_PUBLISHERS
/* Nodes that may open one service. */
#define GBAR_MAX_NODES 32
/* The event services: notifiers and listeners. */
#define GBAR_EVENT_SERVICE_MAX_NOTIFIERS 8
#define GBAR_EVENT_SERVICE_MAX_LISTENERS 32
/* The most points of the g grid: the longest gbar/likelihood payload (doubles). */
#define GBAR_MAX_GRID_POINTS 100000

/* In C++17 and later (as iceoryx2's C++ binding requires) each struct carries IOX2_TYPE_NAME; an
 * older C++ gets the layouts only (an out-of-line definition would be needed before C++17). */
#if defined(__cplusplus) && __cplusplus >= 201703L
#define GBAR_IOX2_TYPE_NAME(name) static constexpr const char* IOX2_TYPE_NAME = name;
#else
#define GBAR_IOX2_TYPE_NAME(name)
#endif

#define GBAR_SURFACE_WALL 0
#define GBAR_SURFACE_FLOOR 1
#define GBAR_SURFACE_CEILING 2
#define GBAR_SURFACE_DISK_UPPER 3
#define GBAR_SURFACE_DISK_LOWER 4

/* Type name "gbar::AnnihilationEvent", 56 bytes. */
typedef struct gbar_annihilation_event {
    GBAR_IOX2_TYPE_NAME(GBAR_ANNIHILATION_EVENT_TYPE_NAME)
    int64_t stamp_ns; /* ns since the Unix epoch */
    uint32_t run_id;
    uint8_t surface; /* GBAR_SURFACE_* */
    uint8_t _reserved[3];
    uint64_t event_id; /* consecutive from 0 within a run */
    double x_m;
    double y_m;
    double z_m;
    double t_s; /* detected time since the photodetachment trigger */
} gbar_annihilation_event;

/* Type name "gbar::GravityEstimate", 176 bytes. Booleans are one byte, 0 or 1. The estimate
 * is that of the whole run only when run_ended is 1 and n_missing and n_conflicting are 0;
 * before any event is used (n_used 0) the estimate fields are NaN. */
typedef struct gbar_gravity_estimate {
    GBAR_IOX2_TYPE_NAME(GBAR_GRAVITY_ESTIMATE_TYPE_NAME)
    int64_t stamp_ns;
    uint32_t run_id;
    uint8_t run_ended; /* the source's end of run was received */
    uint8_t truncated; /* the g grid cuts the likelihood: the intervals are cut */
    uint8_t nuisance_count; /* nuisance parameters the estimate is marginalised over */
    uint8_t nuisance_at_prior_limit; /* a nuisance posterior is cut at its prior: do not use */
    uint64_t n_received;
    uint64_t n_used;
    uint64_t n_rejected;
    uint64_t n_duplicate;
    uint64_t n_conflicting; /* second copies of an id with another content */
    uint64_t n_missing; /* exact once run_ended */
    uint64_t n_run_events; /* when run_ended: the run's ids are 0 .. n_run_events-1 */
    double g_mean_m_s2;
    double g_std_m_s2;
    double g_mle_m_s2;
    double ci68_low_m_s2;
    double ci68_high_m_s2;
    double ci95_low_m_s2;
    double ci95_high_m_s2;
    double p_g_negative; /* P(g < 0) with a flat prior on +-sign_prior_limit_m_s2 */
    double sign_prior_limit_m_s2;
    double target_rel_precision; /* NaN without a target */
    double events_to_target; /* further chamber events to the target; 0 once reached */
    double nuisance_ci68_width_ratio; /* marginal 68 % width / width with them fixed; NaN without */
    uint8_t nuisance_coarse; /* the nuisance posterior lies on few nodes: more points */
    uint8_t _reserved[7];
} gbar_gravity_estimate;

/* Type name "gbar::LikelihoodHeader", 40 bytes: the user header of gbar/likelihood, whose
 * payload is a slice of double (type name "f64"). */
typedef struct gbar_likelihood_header {
    GBAR_IOX2_TYPE_NAME(GBAR_LIKELIHOOD_HEADER_TYPE_NAME)
    int64_t stamp_ns;
    uint32_t run_id;
    uint32_t _reserved;
    uint64_t n_used;
    double g_first_m_s2;
    double g_step_m_s2;
} gbar_likelihood_header;

/* Type name "gbar::RunInfoHeader", 24 bytes: the user header of gbar/run_info, whose payload
 * is a slice of uint8_t (type name "u8"): the run's configuration, TOML in UTF-8. Published
 * before the run's first event (ended 0) and after its last (ended 1); its readers are woken
 * through the event service gbar/events. */
typedef struct gbar_run_info_header {
    GBAR_IOX2_TYPE_NAME(GBAR_RUN_INFO_HEADER_TYPE_NAME)
    int64_t stamp_ns;
    uint32_t run_id;
    uint8_t ended;
    uint8_t interrupted; /* when ended: the source was stopped early */
    uint8_t _reserved[2];
    uint64_t n_events; /* when ended: the run's ids are 0 .. n_events-1 */
} gbar_run_info_header;

#endif
