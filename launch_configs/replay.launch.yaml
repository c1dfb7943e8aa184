# Replay an event CSV (e.g. from `gbar simulate`) through the estimator, as fast as it takes
# them, then print the final estimate.
#   gbar launch launch_configs/replay.launch.yaml events:=RUN.csv [config:=FILE] [rate:=HZ]
launch:
- arg: {name: events}
- arg: {name: config, default: "$(dirname)/paper-walls.toml"}
- arg: {name: run_id, default: "1"}
- arg: {name: prefix, default: "gbar_"}
- executable:
    name: estimator
    cmd: >-
      gbar estimator --config $(var config) --iox2-prefix $(var prefix) --input iox2 --publish iox2,ros2 --exit-when-idle 2
- executable:
    name: source
    cmd: >-
      gbar source --config $(var config) --iox2-prefix $(var prefix) --transport iox2 --replay $(var events)
      --run-id $(var run_id) --wait-for-readers 1
