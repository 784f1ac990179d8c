"""dSLATE: entities (identity z, state s) from pixels, and the perception node (paper §2.1, App.
B.1).

Public API (import the submodules; this package import stays light):

* ``ha_perception.api.Perception.from_checkpoint(path).encode(images[, actions]) -> Entities``
* ``ha_perception.api.default_checkpoint(env) -> Path`` (the checkpoint shipped in
  ``data/checkpoints``)
* ``ha_perception.training.train.train(...)`` / ``ha train`` (``ha_perception.cli.train``), and
  ``ha perceive`` (``ha_perception.cli.perceive``)
* ``ha_perception.config.named_config("paper" | "cpu", env)``
"""
