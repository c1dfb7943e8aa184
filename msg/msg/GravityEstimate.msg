# Current estimate of the antimatter gravity acceleration g from the events of a run.
# g_mean is the mean of the normalised likelihood (the seed paper's estimator), m/s^2.
#
# A number here is exact or flagged: the estimate is that of the whole run only when
# run_ended is true and n_missing and n_conflicting are 0. Before any event is used
# (n_used == 0) every estimate field is NaN: no data, no estimate.

builtin_interfaces/Time stamp
uint32 run_id
# Event samples received (duplicates included).
uint64 n_received
# Events folded into the likelihood.
uint64 n_used
# Events refused (invalid, another run, undecodable, no g of the grid explains them).
uint64 n_rejected
# Second copies of an event id, identical to the first: ignored.
uint64 n_duplicate
# Second copies of an event id whose content differs from the first (two sources on one run
# id): the first copy is kept, and the run's estimate is suspect.
uint64 n_conflicting
# Event ids of the run never received. While the run is open: the ids below the largest id
# seen. Once the source's end of run is received: exact, the ids 0 .. n_run_events-1 missing.
uint64 n_missing
# The source's end of run was received: the run has n_run_events events (ids 0 ..
# n_run_events-1) and n_missing is exact.
bool run_ended
uint64 n_run_events
# The likelihood does not vanish at an end of the g grid: the intervals are cut there.
bool truncated
float64 g_mean_m_s2
float64 g_std_m_s2
float64 g_mle_m_s2
float64 ci68_low_m_s2
float64 ci68_high_m_s2
float64 ci95_low_m_s2
float64 ci95_high_m_s2
# The probability that g < 0 given the events used, with a flat prior on
# [-sign_prior_limit_m_s2, sign_prior_limit_m_s2] (the estimate's own prior excludes g < 0).
# 0 when the likelihood at g <= 0 is below e^-40 of its maximum. NaN before any event is used.
float64 p_g_negative
float64 sign_prior_limit_m_s2
# With a target relative precision (gbar estimator --target-precision; NaN without one): the
# further chamber events expected to bring g_std_m_s2 to target_rel_precision * |g_mean_m_s2|, at
# the configuration's Fisher information per event (the Cramer-Rao rate: a lower estimate while
# the run is short). 0 once reached; NaN without a target or an estimate.
float64 target_rel_precision
float64 events_to_target
# Nuisance parameters (gbar estimator with [estimator] nuisance): how many the estimate and its
# intervals are marginalised over; 0 when every parameter is fixed at its configured value.
uint8 nuisance_count
# The posterior of a nuisance parameter is cut at its prior's limit (+-3 sigma): the events want
# a value the prior excludes (a wrong configured value or sigma), and the interval of g is then
# too narrow and shifted. Do not use the interval.
bool nuisance_at_prior_limit
# The marginal 68 % interval's width over that of the estimate with the nuisance parameters fixed
# at their configured values: the cost of not knowing them. NaN without nuisance parameters or an
# estimate, or when the events exclude the configured values.
float64 nuisance_ci68_width_ratio
# The posterior of the nuisance parameters lies on fewer than 1.5 of their nodes: the nodes are
# coarse for what the events say of them (configure more points). A note: such draws' 68 %
# intervals were measured to cover g as often as the others (docs/paper-nuisance).
bool nuisance_coarse
