"""Navigation policy: networks, rollouts, PPO/DD-PPO, imitation warm start."""
