"""Planner service: the reliability-conditioned, guidance-steered diffusion trajectory planner."""
