"""Which source makes the slot states on the entity topics (``EntitiesInfo``), and its
std_msgs/String codec (JSON); :mod:`.codecs` holds the other messages' codecs. std_msgs loads
with the codec only: the eval harness checks an ``EntitiesInfo`` without ROS."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

from .entities import Entities
from .errors import CodecError
from .vocabulary import ENTITY_SOURCES

__all__ = ["EntitiesInfo", "entities_info_to_msg", "msg_to_entities_info"]


@dataclass(frozen=True)
class EntitiesInfo:
    """Which source makes the slot states on the entity topics, and their widths.

    ``source`` is ``oracle`` (ground truth, from the sim bridge) or ``dslate`` (the perception
    node); ``checkpoint`` names the dSLATE weights (a short SHA-256 of the file, empty for the
    oracle) and ``checkpoint_path`` where they were loaded from. A planner compares these with
    its graph before it plans on a pair.
    """

    source: str
    z_dim: int
    s_dim: int
    num_tokens: int
    checkpoint: str = ""
    checkpoint_path: str = ""

    def __post_init__(self) -> None:
        if self.source not in ENTITY_SOURCES:
            raise CodecError(f"entities source must be {' or '.join(ENTITY_SOURCES)}, got "
                             f"{self.source!r}")
        if min(self.z_dim, self.s_dim, self.num_tokens) < 1:
            raise CodecError(f"entity widths must be >= 1, got {self.z_dim}, {self.s_dim}, "
                             f"{self.num_tokens}")

    def mismatch(self, entities: Entities, source: str | None = None) -> str | None:
        """Why ``entities`` cannot come from this source (None when their widths agree), or be
        planned on as ``source`` entities (when given)."""
        if source is not None and source != self.source:
            return (f"slot states come from {self.source}, but this planner plans on {source} "
                    "entities")
        got = (entities.z.shape[-1], entities.s.shape[-1], entities.attn.shape[-1])
        want = (self.z_dim, self.s_dim, self.num_tokens)
        if got != want:
            return f"slot states have (Dz, Ds, N) = {got}, but {self.source} announced {want}"
        return None

    def weights_mismatch(self, sha: str | None) -> str | None:
        """Why these slot states do not come from the dSLATE weights ``sha`` a graph was built on
        (None when they do, or either is not named)."""
        if not sha or not self.checkpoint or self.checkpoint == sha:
            return None
        where = f" ({self.checkpoint_path})" if self.checkpoint_path else ""
        return (f"slot states come from dSLATE weights {self.checkpoint}, but the graph was built "
                f"on {sha}{where}")


def entities_info_to_msg(info: EntitiesInfo):
    """The std_msgs/String JSON of ``info``."""
    from std_msgs.msg import String

    return String(data=json.dumps(asdict(info), sort_keys=True))


def msg_to_entities_info(msg) -> EntitiesInfo:
    try:
        body = json.loads(msg.data)
        if not isinstance(body, dict):
            raise TypeError("not a JSON object")
        return EntitiesInfo(**{f.name: body[f.name] for f in fields(EntitiesInfo)
                               if f.name in body})
    except (ValueError, TypeError) as exc:  # CodecError is a ValueError
        raise CodecError(f"entities info is not an EntitiesInfo JSON: {exc}") from None
