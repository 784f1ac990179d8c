"""Hierarchical Abstraction: the transition graph, action selection, baselines, evaluation and the planner node; also the `ha` CLI."""
