# defaults of the recorder node (generated from RecorderConfig; ros2 run ... --ros-args --params-file THIS)
/**:
  ros__parameters:
    bag: ""
    nice: 10
