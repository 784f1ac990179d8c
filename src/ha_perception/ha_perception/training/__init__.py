"""dSLATE's training (``ha train``: ``train``, ``trainer``, ``config``, ``runlog``) and its
held-out evaluation (``evaluate``, through ``Perception.encode``), on the offline datasets of
``ha_sim_bridge`` (``videos``): the only part of the package that reads the simulator's data."""
