"""Where the planner's entities come from: the oracle (ground truth) or dSLATE (pixels).

At control time a source turns an env step's ``(obs, info)`` into the current and goal
``Entities`` (Alg. 2 l.4); for graph building, :func:`dataset_chunks` turns an offline dataset
into the entity-set videos Alg. 1 consumes (l.4: ``model(o_t, a_t, o_t+1)``).

* ``oracle``: :mod:`ha_sim_bridge.oracle` (slots in object order, exact masks).
* ``dslate``: :class:`ha_perception.api.Perception` (imported lazily: torch stays out of the
  planner core). Dataset videos are filtered with their actions, so slot k follows one object
  through a video as isolate requires.

Each source says what makes its entities (``info``: the ``EntitiesInfo`` that the sim bridge or
the perception node would latch), and :class:`CheckedSource` runs the planner node's gate
(:func:`ha_planner.session.check_compatible`) on it, so ``ha eval`` refuses a graph built on
another checkpoint or env as the ROS stack does.

Shapes: C episodes per chunk, T frames, K slots, H x W images.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Protocol

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.entities_info import EntitiesInfo
from ha_msgs_py.envs import env_spec
from ha_msgs_py.errors import OperationError, UsageError
from ha_msgs_py.vocabulary import ENTITY_SOURCES
from ha_planner.build import TransitionChunk
from ha_planner.session import check_compatible, graph_misfit

from ..executors.units import Executor, run_units

__all__ = ["EntitySource", "OracleSource", "DslateSource", "CheckedSource",
           "make_entity_source",
           "dataset_chunks", "encode_chunk", "graph_source", "load_perception"]

_ORACLE_KEYS = ("segmentation", "positions", "heights", "colors", "mesh_ids", "actions", "moved")


class EntitySource(Protocol):
    """Per-episode entity extraction: ``reset()`` at episode start, then ``(current, goal)``."""

    def reset(self) -> None: ...

    def __call__(self, obs: dict, info: dict) -> tuple[Entities, Entities]: ...

    def info(self, entities: Entities) -> EntitiesInfo: ...


def _widths(entities: Entities) -> tuple[int, int, int]:
    return entities.z.shape[-1], entities.s.shape[-1], entities.attn.shape[-1]


class OracleSource:
    """Ground-truth entities from ``info`` (the goal is computed once per episode)."""

    def __init__(self, num_slots: int | None = None, token_size: int = 4) -> None:
        self.num_slots, self.token_size = num_slots, token_size
        self._goal: Entities | None = None

    def reset(self) -> None:
        self._goal = None

    def __call__(self, obs: dict, info: dict) -> tuple[Entities, Entities]:
        from ha_sim_bridge.oracle import current_entities, goal_entities

        if self._goal is None:
            self._goal = goal_entities(info, self.num_slots, self.token_size)
        return current_entities(info, self.num_slots, self.token_size), self._goal

    def info(self, entities: Entities) -> EntitiesInfo:
        """What the sim bridge latches for its oracle slot states (their widths)."""
        return EntitiesInfo("oracle", *_widths(entities))


class DslateSource:
    """dSLATE entities of ``obs["image"]`` and ``obs["goal"]`` (the goal encoded once per episode).

    ``num_slots`` None: K = objects + 1 for each episode (the default K at inference).
    """

    def __init__(self, perception, num_slots: int | None = None, iterations: int | None = None,
                 seed: int = 0, checkpoint_path: str = "") -> None:
        self.perception, self.num_slots, self.iterations, self.seed = (
            perception, num_slots, iterations, seed)
        self.checkpoint_path = checkpoint_path
        self._goal: Entities | None = None
        self._k = num_slots

    def reset(self) -> None:
        self._goal = None

    def _encode(self, images: np.ndarray, num_slots: int) -> Entities:
        return self.perception.encode(images, num_slots=num_slots, iterations=self.iterations,
                                      seed=self.seed)

    def __call__(self, obs: dict, info: dict) -> tuple[Entities, Entities]:
        if self._goal is None:
            # K = objects + 1 unless fixed: the scene's object count is the one thing taken from
            # info, as the paper sets K per test scene (the pixels alone decide everything else)
            self._k = self.num_slots if self.num_slots is not None else len(info["colors"]) + 1
            both = self._encode(np.stack([obs["image"], obs["goal"]]), self._k)
            self._goal = both[1]
            return both[0], self._goal
        return self._encode(obs["image"][None], self._k)[0], self._goal

    def info(self, entities: Entities) -> EntitiesInfo:
        """What the perception node latches for these weights."""
        fingerprint = self.perception.fingerprint
        return EntitiesInfo("dslate", *_widths(entities), fingerprint, self.checkpoint_path)


class CheckedSource:
    """``source``, with each episode's first (current, goal) checked against ``graph`` as the
    planner node checks slot states (:func:`ha_planner.session.check_compatible`); a misfit is
    a :class:`UsageError` naming ``where`` (the graph's directory)."""

    def __init__(self, source: EntitySource, graph, kind: str, where: str) -> None:
        self.check_graph(graph, kind, where)
        self.source, self.graph, self.kind, self.where = source, graph, kind, where
        self._checked = False

    @staticmethod
    def check_graph(graph, kind: str, where: str) -> None:
        """The gate's graph part (:func:`ha_planner.session.graph_misfit`: the entities source the
        graph was built on), before any entity is made: a UsageError naming ``where``."""
        if wrong := graph_misfit(graph, kind):
            raise UsageError(f"{where} does not fit the {kind} entities: the graph {wrong}")

    def reset(self) -> None:
        self.source.reset()
        self._checked = False

    def __call__(self, obs: dict, info: dict) -> tuple[Entities, Entities]:
        current, goal = self.source(obs, info)
        if not self._checked:
            for entities in (goal, current):
                announced = self.source.info(entities)
                wrong = check_compatible(self.graph, announced, entities, self.kind)
                if wrong:
                    raise UsageError(f"{self.where} does not fit the {self.kind} entities: "
                                     f"{wrong}")
            self._checked = True
        return current, goal


def load_perception(env_name: str, checkpoint: str | os.PathLike | None = None,
                    device: str = "auto"):
    """A :class:`ha_perception.api.Perception` from ``checkpoint`` or the env's shipped one, on
    ``device``. A checkpoint whose config.json names another env than ``env_name`` (or the env
    whose checkpoint it shares, ``EnvSpec.checkpoint_env``) is refused in one line: its entities
    would be another scene's (``ha graph build``, ``ha eval`` and ``ha baseline build-mgs`` all
    load it here)."""
    try:
        from ha_perception.api import Perception, default_checkpoint
    except ImportError as exc:  # torch or the perception package missing
        raise OperationError(f"dslate entities need ha_perception: {exc}") from None
    path = checkpoint if checkpoint is not None else default_checkpoint(env_name)
    perception = Perception.from_checkpoint(path, device)
    trained = perception.meta.get("env")
    if trained and trained not in (env_name, env_spec(env_name).checkpoint_env):
        raise UsageError(f"checkpoint {path} was trained on {trained}, not {env_name}; give "
                         f"--checkpoint a {env_name} checkpoint (or none: the shipped one)")
    return perception


def make_entity_source(kind: str, env_name: str, num_slots: int | None = None,
                       checkpoint: str | os.PathLike | None = None, iterations: int | None = None,
                       token_size: int = 4, device: str = "auto") -> EntitySource:
    """An :class:`EntitySource` of ``kind`` (``oracle`` or ``dslate``)."""
    if kind == "oracle":
        return OracleSource(num_slots, token_size)
    if kind == "dslate":
        return DslateSource(load_perception(env_name, checkpoint, device), num_slots, iterations,
                            checkpoint_path="" if checkpoint is None else str(checkpoint))
    raise UsageError(f"unknown entities {kind!r}; choose one of {', '.join(ENTITY_SOURCES)}")


def graph_source(dataset, kind: str, checkpoint: str | os.PathLike | None = None,
                 num_slots: int | None = None) -> dict:
    """What a graph built on ``dataset``'s ``kind`` entities records of them (GraphMeta fields):
    the env, the data, the checkpoint and K given, and the dSLATE weights' fingerprint, which
    names them wherever they are copied (the planner checks it)."""
    meta = {"env": dataset.meta["env"], "entities": kind, "data": str(dataset.root),
            "data_meta": dataset.meta,
            "checkpoint": None if checkpoint is None else str(checkpoint),
            "num_slots": num_slots}
    if kind == "dslate":
        from ha_perception.api import default_checkpoint
        from ha_perception.checkpoint import weights_fingerprint

        meta["checkpoint_sha"] = weights_fingerprint(checkpoint
                                                     or default_checkpoint(meta["env"]))
    return meta


#: this worker process's dataset and dSLATE model, for the encoding job it ran last
_ENCODER: dict = {}


def encode_chunk(job: tuple[str, str | None, int | None, int | None], bounds: tuple[int, int],
                 ) -> dict[str, np.ndarray]:
    """One unit of the dSLATE encoding pass, in any worker: the videos of episodes [lo, hi) of
    the dataset at ``job[0]`` filtered with their actions (checkpoint, K, iterations: the rest
    of ``job``): ``{"z", "s", "attn"}`` [C, T, K, ...]."""
    from ha_sim_bridge.dataset import OfflineDataset

    root, checkpoint, num_slots, iterations = job
    if _ENCODER.get("key") != (root, checkpoint):
        dataset = OfflineDataset(root)
        _ENCODER.clear()
        _ENCODER.update(key=(root, checkpoint), dataset=dataset,
                        perception=load_perception(dataset.meta["env"], checkpoint))
    arrays = _ENCODER["dataset"].load(("images", "actions"), *bounds)
    ent = _ENCODER["perception"].encode(arrays["images"], arrays["actions"], num_slots=num_slots,
                                        iterations=iterations)
    return {"z": ent.z, "s": ent.s, "attn": ent.attn}


def dataset_chunks(dataset, kind: str = "oracle", num_slots: int | None = None,
                   checkpoint: str | os.PathLike | None = None, chunk_episodes: int | None = None,
                   max_episodes: int | None = None, iterations: int | None = None,
                   progress: bool = True, cache_bytes: int = 1 << 30,
                   executor: Executor | None = None,
                   ) -> Callable[[], Iterator[TransitionChunk]]:
    """Alg. 1 l.4 over an ``OfflineDataset``: a re-iterable stream of :class:`TransitionChunk`.

    Chunks are kept in memory for the second pass while they fit in ``cache_bytes``; dSLATE
    chunks are always kept (encoding is the expensive part), oracle ones are recomputed beyond.
    ``chunk_episodes`` defaults to 250 (oracle) or 32 (dSLATE, whose batches hold T frames each).
    With an ``executor`` the dSLATE chunks are encoded as units of work on it
    (:func:`encode_chunk`; the same entities, each chunk seeded alike wherever it runs).
    """
    if chunk_episodes is None:
        chunk_episodes = 250 if kind == "oracle" else 32
    if kind not in ENTITY_SOURCES:
        raise UsageError(f"unknown entities {kind!r}; choose one of {', '.join(ENTITY_SOURCES)}")
    if kind == "oracle" and dataset.meta.get("source"):
        raise UsageError(f"the dataset at {dataset.root} was imported (from a "
                         f"{dataset.meta['source']}): its frames carry no ground truth for "
                         f"oracle entities; use --entities dslate")
    total = len(dataset) if max_episodes is None else min(len(dataset), int(max_episodes))
    if total < 1:
        raise UsageError(f"the dataset at {dataset.root} holds no episodes")
    low, high = (np.asarray(dataset.meta["workspace_low"]),
                 np.asarray(dataset.meta["workspace_high"]))
    perception = load_perception(dataset.meta["env"], checkpoint) if kind == "dslate" else None
    if kind == "oracle":
        layout = env_spec(dataset.meta["env"]).oracle_state
    cache: list[TransitionChunk] = []
    state = {"complete": False, "bytes": 0}

    def oracle_chunk(lo: int, hi: int) -> TransitionChunk:
        from ha_sim_bridge.oracle import dataset_entities

        arrays = dataset.load(_ORACLE_KEYS, lo, hi)
        ent = dataset_entities(arrays, low, high, num_slots, state=layout)
        return TransitionChunk(ent, arrays["actions"], arrays["moved"], slot_is_object=True)

    def dslate_chunk(lo: int, hi: int) -> TransitionChunk:
        arrays = dataset.load(("images", "actions"), lo, hi)
        ent = perception.encode(arrays["images"], arrays["actions"], num_slots=num_slots,
                                iterations=iterations)
        return TransitionChunk(ent, arrays["actions"])

    def encoded() -> Iterator[TransitionChunk]:
        bounds = [(lo, min(lo + chunk_episodes, total)) for lo in range(0, total, chunk_episodes)]
        job = (str(Path(dataset.root).resolve()),
               None if checkpoint is None else str(Path(checkpoint).resolve()), num_slots,
               iterations)
        parts: list = [None] * len(bounds)
        for i, value in run_units(executor, partial(encode_chunk, job), bounds,
                                  [f"episodes {lo}-{hi - 1}" for lo, hi in bounds],
                                  desc="entities (dslate)", progress=progress):
            parts[i] = value
        for (lo, hi), value in zip(bounds, parts):
            actions = dataset.load(("actions",), lo, hi)["actions"]
            cache.append(TransitionChunk(Entities(value["z"], value["s"], value["attn"]),
                                         actions))
        state["complete"] = True
        yield from cache

    def chunks() -> Iterator[TransitionChunk]:
        from tqdm import tqdm

        if state["complete"]:
            yield from cache
            return
        if kind == "dslate" and executor is not None:
            yield from encoded()
            return
        make = oracle_chunk if kind == "oracle" else dslate_chunk
        keep, state["bytes"] = True, 0
        cache.clear()
        with tqdm(total=total, unit="ep", desc=f"entities ({kind})", disable=not progress) as bar:
            for lo in range(0, total, chunk_episodes):
                chunk = make(lo, min(lo + chunk_episodes, total))
                e = chunk.entities
                state["bytes"] += e.z.nbytes + e.s.nbytes + e.attn.nbytes
                keep = keep and (kind == "dslate" or state["bytes"] <= cache_bytes)
                if keep:
                    cache.append(chunk)
                bar.update(chunk.actions.shape[0])
                yield chunk
        state["complete"] = keep
        if not keep:
            cache.clear()
    return chunks
