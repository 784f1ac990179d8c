"""Test doubles for calling a node's callbacks directly: a logger and a publisher that record,
a Context that cleans up its nodes, and an untrained dSLATE checkpoint on disk."""
from __future__ import annotations

import json
import threading
from contextlib import contextmanager
from pathlib import Path

import rclpy
from rclpy.context import Context


class Log:
    """Stands in for a node's logger: every call as (level, message, keyword arguments); ``event``
    is set on each call (for a worker thread's logs)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, dict]] = []
        self.event = threading.Event()

    def __getattr__(self, level):
        def record(msg, **kw):
            self.calls.append((level, msg, kw))
            self.event.set()
        return record

    def lines(self, level: str) -> list[str]:
        return [m for lv, m, _ in self.calls if lv == level]


class Sent:
    """Stands in for a publisher: every message published, in order."""

    def __init__(self) -> None:
        self.msgs: list = []

    def publish(self, msg) -> None:
        self.msgs.append(msg)


def record_logs(monkeypatch, node_class) -> Log:
    """Every logger call of ``node_class`` instances goes to the returned :class:`Log`."""
    log = Log()
    monkeypatch.setattr(node_class, "get_logger", lambda self: log)
    return log


@contextmanager
def node_context():
    """(a fresh initialised Context, a list for the nodes made in it): on exit the nodes are
    destroyed, then the context is shut down."""
    context = Context()
    rclpy.init(context=context)
    nodes: list = []
    try:
        yield context, nodes
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


def untrained_checkpoint(path: Path) -> Path:
    """A ``cpu``-config dSLATE checkpoint with untrained weights in ``path`` (a directory)."""
    import torch

    from ha_perception.checkpoint import FORMAT, atomic_save
    from ha_perception.config import config_to_dict, named_config
    from ha_perception.model import build_model

    torch.manual_seed(0)  # the same weights in every run
    cfg, _ = named_config("cpu")
    (path / "config.json").write_text(json.dumps({"format": FORMAT, "model": config_to_dict(cfg)}))
    atomic_save({"model": build_model(cfg).state_dict()}, path / "model.pt")
    return path
