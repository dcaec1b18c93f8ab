"""Grasp planning: palm grid, attractor and IK steps, planner loop, quality, baseline, CLI."""
