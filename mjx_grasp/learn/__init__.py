"""The learners: the PPO family's make_train (DWL-PPO, PPO-Lagrangian, PPO) with its losses,
multiplier, networks and rollouts, and the off-policy baselines."""
