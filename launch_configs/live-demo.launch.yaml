# The live demo: a source simulating a few events per second, the estimator, and the shift
# crew's monitor, on both transports (iceoryx2 shared memory and ROS 2 topics on loopback).
#   gbar launch launch_configs/live-demo.launch.yaml [config:=FILE] [rate:=HZ] [atoms:=N]
# In a terminal the monitor has the screen (the others log to ~/.ros/log/gbar-launch-*/);
# press q to end the demo. Without a terminal the monitor prints a line per second and the
# demo ends when the estimator has stopped. Also from another terminal: `gbar monitor`,
# `gbar echo estimate` (iceoryx2) or, with ROS 2 sourced,
# `ros2 topic echo /gbar/estimate gbar_msgs/msg/GravityEstimate`.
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
    emulate_tty: true
    on_exit: shutdown
