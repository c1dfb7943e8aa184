/* The shared-memory layouts of gbar (iceoryx2 services gbar/events, gbar/estimate,
 * gbar/likelihood) for C and C++ peers. They mirror src/transport/iox2.rs and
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

/* Type name "gbar::GravityEstimate", 112 bytes. */
typedef struct gbar_gravity_estimate {
    int64_t stamp_ns;
    uint32_t run_id;
    uint32_t _reserved;
    uint64_t n_received;
    uint64_t n_used;
    uint64_t n_rejected;
    uint64_t n_duplicate;
    uint64_t n_missing;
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

#endif
