"""``ha view``: a running stack's topics served to Foxglove over its WebSocket protocol, from
this process, with the foxglove-sdk package (pip only; no C++ bridge, no foxglove_bridge node).

A viewer node subscribes raw to every recorded topic (``ha_msgs_py.topics.RECORDED``, exactly
as the recorder does: :func:`ha_lab.recorder.subscribe_recorded`) and logs each message's CDR
bytes on a Foxglove channel of the same name, encoding ``cdr`` with the ``ros2msg`` schema of
its type (the definitions a bag carries, :func:`ha_lab.bag_format.msgdef`), stamped with its
receive time. Foxglove then opens ``ws://HOST:PORT`` ("Foxglove WebSocket" connection) and
decodes every topic itself; the layout ``share/ha_lab/viz/ha.foxglove.json`` shows them.

foxglove-sdk is an optional extra of ``ha_lab`` (``pip install 'ha_lab[view]'``); without it
``ha view`` says so in one line.
"""
from __future__ import annotations

import time

from rclpy.node import Node

from ha_msgs_py.errors import UsageError

from .bag_format import msgdef
from .recorder import subscribe_recorded

__all__ = ["ViewerNode", "foxglove_sdk"]


def foxglove_sdk():
    """The ``foxglove`` module; UsageError in one line when the extra is not installed."""
    try:
        import foxglove
    except ImportError:
        raise UsageError("ha view needs foxglove-sdk, an optional extra: pip install "
                         "'ha_lab[view]' (or pip install foxglove-sdk)") from None
    return foxglove


class ViewerNode(Node):
    """Every recorded topic onto a Foxglove channel of the same name (module doc); ``context``
    is the foxglove Context the channels log into (None: the SDK's default, which the WebSocket
    server of :func:`foxglove.start_server` serves). ``**kwargs`` go to Node."""

    def __init__(self, foxglove_context=None, **kwargs) -> None:
        super().__init__("viewer", **kwargs)
        foxglove = foxglove_sdk()
        self.counts: dict[str, int] = {}  #: messages forwarded per topic (resolved name)
        self.channels = {}
        for name, interface in subscribe_recorded(self, self._on_message):
            schema = foxglove.Schema(name=interface.type, encoding="ros2msg",
                                     data=msgdef(interface.type).encode())
            self.channels[name] = foxglove.Channel(name, schema=schema, message_encoding="cdr",
                                                   context=foxglove_context)
            self.counts[name] = 0

    def _on_message(self, topic: str, data: bytes, info) -> None:
        self.channels[topic].log(bytes(data), log_time=time.time_ns())
        self.counts[topic] += 1
