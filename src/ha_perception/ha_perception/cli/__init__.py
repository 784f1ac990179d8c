"""Perception's ``ha`` subcommands, one module each: ``ha train`` (:mod:`.train`) and ``ha
perceive`` (:mod:`.perceive`). Each exposes ``register(subparsers)``; :mod:`ha_lab.cli` assembles
them."""
from __future__ import annotations
