"""Haptic Bayesian exploration of grasp stability (paper 003)."""
