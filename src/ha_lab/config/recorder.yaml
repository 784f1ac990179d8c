# defaults of the recorder node (generated from RecorderConfig; ros2 run ... --ros-args --params-file THIS)
recorder:
  ros__parameters:
    bag: ""
    nice: 10
