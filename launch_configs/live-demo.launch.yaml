# The live demo: a source simulating a few events per second, the estimator, and the shift
# crew's monitor, on both transports (iceoryx2 shared memory and ROS 2 topics on loopback).
#   gbar launch launch_configs/live-demo.launch.yaml --terminal monitor [config:=FILE] [rate:=HZ] [atoms:=N]
# `--terminal monitor` gives the monitor the terminal: its dashboard has the screen, the others
# log to ~/.ros/log/gbar-launch-*/launch.log, and q ends the demo. Without it, or without a
# terminal, and under ROS 2's own launch (`ros2 launch live-demo.launch.yaml`), the monitor
# prints a line a second and the demo ends when the estimator has stopped; the estimator's and
# the source's log lines (standard error) are on the screen too, as ROS 2's `output: log` has
# them. Also from another terminal: `gbar monitor`, `gbar echo estimate` (iceoryx2) or, with
# ROS 2 sourced, `ros2 topic echo /gbar/estimate gbar_msgs/msg/GravityEstimate`.
launch:
- arg: {name: config, default: "$(dirname)/paper-walls.toml"}
- arg: {name: rate, default: "10"}
- arg: {name: atoms, default: "300"}
- arg: {name: run_id, default: "1"}
- arg: {name: prefix, default: "gbar_"}
- executable:
    name: estimator
    cmd: >-
      gbar estimator --config $(var config) --iox2-prefix $(var prefix) --input iox2 --publish iox2,ros2
      --max-rate 5 --exit-when-idle 5
- executable:
    name: source
    cmd: >-
      gbar source --config $(var config) --iox2-prefix $(var prefix) --transport iox2,ros2 --rate $(var rate)
      --atoms $(var atoms) --seed 2021 --run-id $(var run_id) --wait-for-readers 1
- executable:
    name: monitor
    cmd: gbar monitor --config $(var config) --iox2-prefix $(var prefix) --input iox2
    output: screen
    on_exit: shutdown
