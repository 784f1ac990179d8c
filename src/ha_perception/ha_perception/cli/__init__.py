"""Perception's ``ha`` subcommands, one module each: ``ha train`` (:mod:`.train`) and ``ha perceive``
(:mod:`.perceive`). Each exposes ``register(subparsers)``; :mod:`ha_lab.cli` assembles them."""
from __future__ import annotations

#: the envs a checkpoint can be trained on or shipped for
ENVS = ("block-rearrange", "block-stack", "tabletop-rearrange")
