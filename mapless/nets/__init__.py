"""Network building blocks shared by the visual odometry model and the navigation policy."""
