"""Hierarchical Abstraction's planner: the Alg. 1 / Alg. 2 core and the planner node.

Alg. 1 abstracts a dataset into the factorized transition graph: graph (the graph), graph_meta (its
build config and metadata), graph_files (its versioned files), build (isolate, cluster, bind,
create-edge), kmeans, grouped, action_model and preconditions. Alg. 2 selects actions with it:
scene, control (align, select-constraint) and fallback. session is the pure core of the planner
node (the pair, the compatibility gate, retries); node_params and node are the node itself; shipped
names the graphs shipped with the package. The harness, the baselines and the ``ha`` CLI are the
lab's (``ha_lab``).
"""
