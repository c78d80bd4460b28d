"""Raven II debridement (block transfer) simulator: trajectories, block world, camera, outputs."""
