"""Solving the armatures: one solve, live handlers, the bake and periodic engines, settling."""
