# Replay an event CSV (e.g. from `gbar simulate`) through the estimator, as fast as it takes
# them, then print the final estimate (the estimator's `output: screen`; the source's log lines,
# standard error, are on the screen as ROS 2's default `output: log` has them).
#   gbar launch launch_configs/replay.launch.yaml events:=RUN.csv [config:=FILE]
launch:
- arg: {name: events}
- arg: {name: config, default: "$(dirname)/paper-walls.toml"}
- arg: {name: run_id, default: "1"}
- arg: {name: prefix, default: "gbar_"}
- executable:
    name: estimator
    cmd: >-
      gbar estimator --config $(var config) --iox2-prefix $(var prefix) --input iox2 --publish iox2,ros2 --exit-when-idle 2
    output: screen
- executable:
    name: source
    cmd: >-
      gbar source --config $(var config) --iox2-prefix $(var prefix) --transport iox2 --replay $(var events)
      --run-id $(var run_id) --wait-for-readers 1
