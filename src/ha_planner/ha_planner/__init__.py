"""Hierarchical Abstraction's planner: the Alg. 1 / Alg. 2 core and the planner node.

graph, build, grouped, kmeans, action_model and preconditions abstract a dataset into the
factorized transition graph (Alg. 1); scene, control and fallback select actions with it
(Alg. 2); node and node_params are the planner node, which needs the core alone. The harness,
the baselines and the ``ha`` CLI are the lab's (``ha_lab``).
"""
