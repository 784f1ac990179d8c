# defaults of the sim_bridge node (generated from SimBridgeConfig; ros2 run ... --ros-args --params-file THIS)
/**:
  ros__parameters:
    env: "block-rearrange"
    objects: 4
    setting: "complete"
    seed: 0
    image_size: 0
    horizon_factor: 2.0
    entities: "dslate"
    num_slots: 0
    republish_period: 1.0
    autostart: true
