"""Validation in simulation: MJCF from the planner's scene, MuJoCo (C) and MJX rollouts."""
