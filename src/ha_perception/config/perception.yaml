# defaults of the perception node (generated from PerceptionConfig; ros2 run ... --ros-args --params-file THIS)
/**:
  ros__parameters:
    env: "block-rearrange"
    checkpoint: ""
    num_slots: 0
    threads: 1
    device: "auto"
    compile: false
    image_size: 0
    overlay_period: 0.0
    annotations: true
