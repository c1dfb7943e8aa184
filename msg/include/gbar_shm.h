/* The shared-memory layouts of gbar (iceoryx2 services gbar/events, gbar/estimate,
 * gbar/likelihood, gbar/run_info) for C and C++ peers. They mirror crates/gbar-transport/src/iox2.rs and
 * python/gbar_shm.py; the test suite compiles this header and checks every offset.
 * Use them with the iceoryx2 C/C++ bindings under the type names given below.
 */
#ifndef GBAR_SHM_H
#define GBAR_SHM_H

#include <stdint.h>

#define GBAR_SURFACE_WALL 0
#define GBAR_SURFACE_FLOOR 1
#define GBAR_SURFACE_CEILING 2
#define GBAR_SURFACE_DISK_UPPER 3
#define GBAR_SURFACE_DISK_LOWER 4

/* Type name "gbar::AnnihilationEvent", 56 bytes. */
typedef struct gbar_annihilation_event {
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

/* Type name "gbar::GravityEstimate", 128 bytes. Booleans are one byte, 0 or 1. The estimate
 * is that of the whole run only when run_ended is 1 and n_missing and n_conflicting are 0;
 * before any event is used (n_used 0) the estimate fields are NaN. */
typedef struct gbar_gravity_estimate {
    int64_t stamp_ns;
    uint32_t run_id;
    uint8_t run_ended; /* the source's end of run was received */
    uint8_t truncated; /* the g grid cuts the likelihood: the intervals are cut */
    uint8_t _reserved[2];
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
} gbar_gravity_estimate;

/* Type name "gbar::LikelihoodHeader", 40 bytes: the user header of gbar/likelihood, whose
 * payload is a slice of double (type name "f64"). */
typedef struct gbar_likelihood_header {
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
    int64_t stamp_ns;
    uint32_t run_id;
    uint8_t ended;
    uint8_t interrupted; /* when ended: the source was stopped early */
    uint8_t _reserved[2];
    uint64_t n_events; /* when ended: the run's ids are 0 .. n_events-1 */
} gbar_run_info_header;

#endif
