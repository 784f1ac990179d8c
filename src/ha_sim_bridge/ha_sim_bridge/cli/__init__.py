"""The sim bridge's ``ha`` subcommand ``ha rollout`` (:mod:`.rollout`), exposing
``register(subparsers)``; :mod:`ha_lab.cli` assembles it. ``ha data`` is ``ha_lab.cli.data``:
its executors (``--executor ray|slurm``) are the lab's, and :func:`ha_sim_bridge.dataset.generate`
takes them as a plain ``map_shards`` callable."""
