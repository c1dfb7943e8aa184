# Announces a run: its id and the validated experiment configuration (TOML text).

builtin_interfaces/Time stamp
uint32 run_id
string config_toml
