"""Footstep sequences: straight and curved walks, and an A* footstep planner over terrain.

The paper's controller takes footsteps from a planner or an operator (Section II; V-B uses an
A* planner on the VRC rough terrain). This package is ours, not the paper's.
"""
