"""mapless: realistic PointGoal navigation without a map (Partsey et al., CVPR 2022) on one CPU."""

__version__ = "0.1.0"
