# Current estimate of the antimatter gravity acceleration g from the events of a run.
# g_mean is the mean of the normalised likelihood (the seed paper's estimator), m/s^2.

builtin_interfaces/Time stamp
uint32 run_id
uint64 n_received
uint64 n_used
uint64 n_rejected
uint64 n_duplicate
uint64 n_missing
float64 g_mean_m_s2
float64 g_std_m_s2
float64 g_mle_m_s2
float64 ci68_low_m_s2
float64 ci68_high_m_s2
float64 ci95_low_m_s2
float64 ci95_high_m_s2
