"""The sim bridge's ``ha`` subcommands, one module each: ``ha data`` (:mod:`.data`) and ``ha
rollout`` (:mod:`.rollout`). Each exposes ``register(subparsers)``; :mod:`ha_lab.cli` assembles
them."""
