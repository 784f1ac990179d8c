"""Hierarchical Abstraction, one folder per role.

* this folder: the Alg. 1 / Alg. 2 core (graph, build, kmeans, action_model, preconditions, scene,
  control, fallback) and the planner node (node, node_params), which needs the core alone;
* ``eval/``: the evaluation harness, the method table, entity sources, result rows, reports, plots;
* ``baselines/``: the paper's baselines (Appendix C);
* ``cli/``: the ``ha`` command, its planner subcommands and the ROS stack runner.
"""
