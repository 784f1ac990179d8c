# defaults of the planner node (generated from PlannerConfig; ros2 run ... --ros-args --params-file THIS)
/**:
  ros__parameters:
    env: "block-rearrange"
    graph: ""
    entities: "dslate"
    mode: "service"
    seed: 0
    max_retries: 3
    avoid_no_ops: true
    preset: "paper"
    sample: ""
    edge_action: ""
    fallback: ""
