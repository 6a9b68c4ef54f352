"""Visual odometry: the egomotion network, its training and the Flip / Swap augmentations."""
