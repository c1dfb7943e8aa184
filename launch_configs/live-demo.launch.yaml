# The live demo: a source simulating a few events per second and the estimator, on both
# transports (iceoryx2 shared memory and ROS 2 topics on loopback).
#   gbar launch launch_configs/live-demo.launch.yaml [config:=FILE] [rate:=HZ] [atoms:=N]
# Watch it from another terminal: `gbar echo estimate` (iceoryx2) or, with ROS 2 sourced,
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
