"""MPC baseline: CEM over the dSLATE dynamics in slot space (paper App. C, "MPC").

Each step (receding horizon):

1. the current and goal entity sets h_t, h_g come from dSLATE (as HA's Alg. 2 l.4);
2. ``align`` (HA's, :func:`ha_planner.control.align`) permutes h_t onto h_g by the Hungarian
   algorithm on Euclidean z distances (App. B.3); z is copied by the dynamics, so one
   alignment holds for every rollout;
3. CEM (:mod:`.cem`; 10 iterations, elite ratio 0.05, population 250) searches H-step plans;
   a plan is rolled out in latent space, ŝ_{τ+1} = TD(ŝ_τ, a_τ) with ẑ = z_t (Eq. 1), and costs
   Σ_k ||h_T^k − h_g^k||² with h_T = [z_t, ŝ_T] (App. C);
4. the plan's first action is executed.

CEM searches *pick and place points* (w, w') rather than (w, Δw), each within the workspace
(:class:`ActionBox`), and converts them with Δw = w' − w: the same actions, but a box whose
every point is a well-formed pick-and-place. Coordinates the offline data never varies
(block-rearrange's fixed height z) are held at their value, so the dynamics is never queried
far outside its training distribution.

The model is used through its public modules only: ``Perception.model.dynamics.predict_state``
is batched over candidates (s [P, K, Ds], a [P, A] -> [P, K, Ds]), so no extra API is needed
(:func:`dynamics_from_perception`). The first step of every plan starts from the same s_t, passed
as ``s_t.expand(P, K, Ds)``: the dynamics then projects the shared state tokens once and attends
to them with one matrix product over the whole population (the same result in fewer kernels).
Several episodes are not batched into one population: on a CPU the forward's cost grows linearly
in P from P = 250 on. ``compile`` (:class:`CompiledPredictor`) fuses the forward's small kernels,
with the same rows. What each of these gave is in results/baselines/block-rearrange/README.md.

Shapes:
    K slots, Dz / Ds identity / state width, P population, H horizon, A = 6 action width,
    F free (searched) pick/place dimensions
"""
from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import UsageError
from ha_perception.compiled import Compiled
from ha_planner.control import align

from ..eval.methods import MethodSpec
from .cem import CEMConfig, optimize

__all__ = ["ActionBox", "CompiledPredictor", "MPCAgent", "MPCConfig", "MPCMethod", "MPCPlanner",
           "dynamics_from_perception", "to_action"]

#: predict_state(s [P, K, Ds], a [P, A]) -> ŝ [P, K, Ds]
StatePredictor = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class MPCConfig:
    """MPC-CEM settings; the CEM defaults are the paper's best (App. C)."""

    horizon: int = 1  #: H, actions per plan (the paper does not state it; 1 = greedy one-move MPC)
    cem: CEMConfig = field(default_factory=CEMConfig)
    seed: int = 0  #: seed of CEM's sampling
    warm_start: bool = True  #: start CEM from the previous plan shifted by one step (H > 1)
    #: goal slots with less attention mass (tokens) are not aligned first: half a token, MPC's
    #: own threshold since its first version (the committed MPC rows ran with it); stricter than
    #: HA's 0.1 (``GraphConfig.min_present``, ``Entities.present``)
    min_present: float = 0.5

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise UsageError(f"horizon must be >= 1, got {self.horizon}")


@dataclass(frozen=True)
class ActionBox:
    """Box of pick points w [3] and place points w' = w + Δw [3]: lower/upper [6] = (w, w')."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, np.float32), np.asarray(self.upper, np.float32)
        if (lo.shape != (6,) or hi.shape != (6,) or np.any(hi < lo)
            or not np.all(np.isfinite(lo + hi))):
            raise UsageError(f"an action box needs finite lower <= upper of shape [6], got {lo} "
                             f"and {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @classmethod
    def from_workspace(cls, low: np.ndarray, high: np.ndarray, fixed: np.ndarray | None = None,
                       values: np.ndarray | None = None) -> ActionBox:
        """Pick and place anywhere in the workspace box low/high [3], except the coordinates
        ``fixed`` [6] bool (of (w, w')), which are held at ``values`` [6]."""
        lower = np.concatenate([low, low]).astype(np.float64)
        upper = np.concatenate([high, high]).astype(np.float64)
        if fixed is not None:
            fixed = np.asarray(fixed, bool)
            lower[fixed] = upper[fixed] = np.asarray(values, np.float64)[fixed]
        return cls(lower, upper)

    @classmethod
    def for_data(cls, low: np.ndarray, high: np.ndarray, actions: np.ndarray,
                 tol: float = 1e-6) -> ActionBox:
        """Workspace box with the pick/place coordinates that dataset ``actions`` (w, Δw) [..., 6]
        never vary held at their value."""
        a = np.asarray(actions, np.float64).reshape(-1, 6)
        pp = np.concatenate([a[:, :3], a[:, :3] + a[:, 3:]], axis=1)
        return cls.from_workspace(low, high, pp.max(axis=0) - pp.min(axis=0) < tol, pp[0])

    @classmethod
    def for_dynamics(cls, low: np.ndarray, high: np.ndarray, action_mean: np.ndarray,
                     action_std: np.ndarray, tol: float = 1e-5) -> ActionBox:
        """Workspace box with the coordinates the dynamics' training actions never varied (std
        below ``tol`` in its stored action statistics [6]) held at their mean: the place coordinate
        d is fixed when both w_d and Δw_d were constant."""
        mean, std = np.asarray(action_mean, np.float64), np.asarray(action_std, np.float64)
        const = std < tol
        fixed = np.concatenate([const[:3], const[:3] & const[3:]])
        return cls.from_workspace(low, high, fixed,
                                  np.concatenate([mean[:3], mean[:3] + mean[3:]]))

    @property
    def free(self) -> np.ndarray:
        """[6] bool: the dimensions CEM searches (the others have zero width and stay fixed)."""
        return self.upper - self.lower > 1e-9


def to_action(pick_place: torch.Tensor) -> torch.Tensor:
    """(w, w') [..., 6] -> the env action (w, Δw = w' − w) [..., 6]."""
    return torch.cat([pick_place[..., :3], pick_place[..., 3:] - pick_place[..., :3]], dim=-1)


def dynamics_from_perception(perception, compile: bool = False) -> StatePredictor:
    """dSLATE's transformer dynamics (Eq. 1) of an ``ha_perception.api.Perception``.

    CEM keeps its populations on the CPU; on another device the states and actions travel to the
    model and the predictions back. ``compile``: run the forward through ``torch.compile``
    (:class:`CompiledPredictor`).
    """
    dynamics = perception.model.dynamics.eval()
    device = perception.device
    predict = CompiledPredictor(dynamics.predict_state) if compile else dynamics.predict_state
    if device.type == "cpu":
        return predict
    return lambda s, a: predict(s.to(device), a.to(device)).cpu()


class CompiledPredictor(Compiled):
    """``predict_state`` through ``torch.compile`` (``ha_perception.compiled.Compiled``): the
    same arithmetic with the small kernels of a P = 250 population fused, compiled once per
    process and slot count, eager after a failed first call (e.g. no C++ compiler on the
    machine). Its timings: results/baselines/block-rearrange/README.md.
    """

    def __init__(self, predict_state: StatePredictor) -> None:
        super().__init__(predict_state, "the dynamics")


class MPCPlanner:
    """CEM in slot space; see the module doc. ``plan`` returns the action for the current step."""

    def __init__(self, predict_state: StatePredictor, box: ActionBox,
                 config: MPCConfig = MPCConfig()) -> None:
        self.predict_state, self.box, self.config = predict_state, box, config
        self._free = torch.from_numpy(box.free)
        self._fixed = torch.from_numpy(box.lower.copy())
        self._lower = torch.from_numpy(box.lower)[self._free].repeat(config.horizon, 1)
        self._upper = torch.from_numpy(box.upper)[self._free].repeat(config.horizon, 1)
        self._gen = torch.Generator().manual_seed(config.seed)
        self._previous: torch.Tensor | None = None
        self.last_cost = float("nan")
        self.last_seconds = 0.0

    def reset(self, seed: int | None = None) -> None:
        """Forget the previous plan (a new episode); optionally reseed CEM."""
        self._previous = None
        if seed is not None:
            self._gen.manual_seed(int(seed))

    def _actions(self, x: torch.Tensor) -> torch.Tensor:
        """Free coordinates x [P, H, F] -> env actions [P, H, 6]."""
        pp = self._fixed.expand(*x.shape[:-1], 6).clone()
        pp[..., self._free] = x
        return to_action(pp)

    def rollout_cost(self, x: torch.Tensor, z_t: torch.Tensor, s_t: torch.Tensor,
                     h_g: torch.Tensor) -> torch.Tensor:
        """Σ_k ||[z_t, ŝ_T]^k − h_g^k||² of plans x [P, H, F] from aligned z_t, s_t [K, D*]: ->
        [P]."""
        actions = self._actions(x)
        p = x.shape[0]
        s = s_t.expand(p, *s_t.shape)
        for tau in range(actions.shape[1]):
            s = self.predict_state(s, actions[:, tau])
        h_t = torch.cat([z_t.expand(p, *z_t.shape), s], dim=-1)
        return ((h_t - h_g) ** 2).sum(dim=(-1, -2))

    @torch.no_grad()
    def plan(self, current: Entities, goal: Entities) -> np.ndarray:
        """The first action float32[6] of the CEM plan from ``current`` toward ``goal`` (unbatched
        sets)."""
        if current.batch_shape or goal.batch_shape or current.num_slots != goal.num_slots:
            raise UsageError("plan needs two unbatched entity sets with the same number of slots")
        start = time.perf_counter()
        perm = align(current, goal, goal.present(self.config.min_present))
        z_t = torch.from_numpy(current.z[perm])
        s_t = torch.from_numpy(current.s[perm])
        h_g = torch.from_numpy(np.concatenate([goal.z, goal.s], axis=-1))
        x0 = None
        if self.config.warm_start and self._previous is not None and self.config.horizon > 1:
            centre = (self._lower[-1:] + self._upper[-1:]) / 2
            x0 = torch.cat([self._previous[1:], centre])
        result = optimize(lambda x: self.rollout_cost(x, z_t, s_t, h_g), self._lower, self._upper,
                          self.config.cem, x0=x0, generator=self._gen)
        self._previous = result.mean
        self.last_cost, self.last_seconds = result.cost, time.perf_counter() - start
        return self._actions(result.x[None])[0, 0].numpy().astype(np.float32)


class MPCAgent:
    """One episode of MPC-CEM on an entity source; ``planner`` is an :class:`MPCPlanner`."""

    def __init__(self, planner: MPCPlanner, source, seed: int | None = None) -> None:
        self.planner, self.source, self.seed = planner, source, seed
        self.stats: Counter = Counter()
        self.plan_seconds: list[float] = []

    def reset(self, obs: dict, info: dict) -> None:
        self.source.reset()
        self.planner.reset(self.seed)

    def act(self, obs: dict, info: dict) -> np.ndarray:
        current, goal = self.source(obs, info)
        action = self.planner.plan(current, goal)
        self.stats["planned"] += 1
        self.plan_seconds.append(self.planner.last_seconds)
        return action


class MPCMethod:
    """``mpc`` for the harness: dSLATE entities and dynamics from ``spec.checkpoint`` (default: the
    shipped one). Options: ``horizon``, ``iterations``, ``population``, ``elite_ratio``,
    ``threads`` (torch, per process; default 1), ``compile`` (``torch.compile`` the dynamics;
    default false) and ``slot_iterations`` (slot attention)."""

    def __init__(self, spec: MethodSpec) -> None:
        from ..eval.entity_sources import DslateSource, load_perception

        if spec.entities != "dslate":
            raise UsageError("mpc rolls out dSLATE's dynamics, so it needs --entities dslate")
        opt = dict(spec.options)
        torch.set_num_threads(int(opt.pop("threads", 1)))
        perception = load_perception(spec.env, spec.checkpoint, spec.device)
        self.source = DslateSource(perception, spec.num_slots, opt.pop("slot_iterations", None))
        self.predict_state = dynamics_from_perception(perception,
                                                      compile=bool(opt.pop("compile", False)))
        dyn = perception.model.dynamics
        self.action_stats = (dyn.action_mean.numpy().copy(), dyn.action_std.numpy().copy())
        cem = {k: opt.pop(k) for k in ("iterations", "population", "elite_ratio") if k in opt}
        self.config = MPCConfig(horizon=int(opt.pop("horizon", 1)), cem=CEMConfig(**cem))
        if opt:
            raise UsageError(f"unknown mpc options {sorted(opt)}")

    def make_agent(self, env, seed: int) -> MPCAgent:
        box = ActionBox.for_dynamics(env.workspace_low, env.workspace_high, *self.action_stats)
        planner = MPCPlanner(self.predict_state, box, replace(self.config, seed=int(seed)))
        return MPCAgent(planner, self.source, seed)


def build_mpc(spec: MethodSpec) -> MPCMethod:
    return MPCMethod(spec)
