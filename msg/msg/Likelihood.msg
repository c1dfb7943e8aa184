# The normalised likelihood l(g) on a uniform grid g_k = g_first + k * g_step (m/s^2);
# it integrates to 1 with step g_step.

builtin_interfaces/Time stamp
uint32 run_id
uint64 n_used
float64 g_first_m_s2
float64 g_step_m_s2
float64[] likelihood
