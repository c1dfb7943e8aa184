# Announces a run and ends it. The source publishes it before the run's first event (ended
# false) and again after its last event (ended true), so that readers know where the run ends:
# a run whose end was received is complete when every id 0 .. n_events-1 arrived, and is
# otherwise exactly n_events minus those received short.

builtin_interfaces/Time stamp
uint32 run_id
# The validated experiment configuration (TOML text).
string config_toml
# false: the run is going on; true: the source has published its last event.
bool ended
# When ended: the run's events are the ids 0 .. n_events-1.
uint64 n_events
# When ended: the source was stopped (signal) before the end of its input; readers keep the
# run open, since a restarted source may complete it.
bool interrupted
