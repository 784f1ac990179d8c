"""ROS 2 glue of the planner package: launching node processes and driving whole episodes."""
