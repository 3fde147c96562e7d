"""Run results in the file formats other robotics tools read: TUM trajectories (evo), ROS map_server maps."""
