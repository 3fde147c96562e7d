"""The LiDAR robot's onboard computer: line extraction, EKF-SLAM, occupancy map and exploration (issue 16)."""
