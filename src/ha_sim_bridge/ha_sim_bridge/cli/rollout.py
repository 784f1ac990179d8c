"""``ha rollout``: scripted episodes from ground truth (oracle) or random actions, with a GIF.

This checks the environments' rules, not any learning: ``--policy oracle`` must solve the
complete setting of block-rearrange and tabletop-rearrange.
"""
from __future__ import annotations

import argparse

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES, HORIZON_FACTOR
from ha_msgs_py.fields import bounded_float, bounded_int
from ha_msgs_py.vocabulary import SETTINGS


def register(subparsers) -> None:
    p = subparsers.add_parser("rollout",
                              help="roll out scripted (oracle) or random episodes and write a GIF",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default=DEFAULT_ENV, help=" | ".join(ENV_NAMES))
    p.add_argument("--policy", choices=("oracle", "random"), default="oracle")
    p.add_argument("--objects", type=bounded_int(1, 64), default=4)
    p.add_argument("--setting", choices=SETTINGS, default=SETTINGS[0])
    p.add_argument("--episodes", type=bounded_int(1, 10**6), default=1)
    p.add_argument("--seed", type=bounded_int(0, 2**31 - 1), default=0,
                   help="episode i is reset with seed + i")
    p.add_argument("--horizon-factor", type=bounded_float(0.01, 1000.0), default=HORIZON_FACTOR,
                   help="horizon = factor x min steps")
    p.add_argument("--gif", default=None, help="write the first episode here (observation | goal)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import numpy as np

    from ..envs import make_env
    from ..episode import run_episode, write_gif

    env = make_env(args.env, num_objects=args.objects, setting=args.setting,
                   horizon_factor=args.horizon_factor)
    if args.policy == "oracle":
        def policy(obs, info):
            return env.oracle_action()
    else:
        def policy(obs, info):
            return env.action_space.sample()
    env.action_space.seed(args.seed)
    scores = []
    try:
        for i in range(args.episodes):
            res = run_episode(env, policy, seed=args.seed + i, record=bool(args.gif) and i == 0)
            scores.append(res.fractional_success)
            print(f"episode {i} seed {args.seed + i}: fractional success "
                  f"{res.fractional_success:.3f} "
                  f"in {res.steps} steps{' (solved)' if res.solved else ''}")
            if res.frames:
                write_gif(args.gif, res.frames)
                print(f"gif: {args.gif}")
    finally:
        env.close()
    print(f"mean fractional success over {len(scores)} episodes: {np.mean(scores):.3f}")
    return 0
