"""The arm's description without ROS, below every other softarm package (docs/DESIGN.md §0)."""
