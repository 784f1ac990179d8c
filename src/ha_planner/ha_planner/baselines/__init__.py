"""The paper's five baselines (Appendix C), run through the same harness as HA (``ha eval``).

==========  =====================================================  ==========================
method      what it is                                             module
==========  =====================================================  ==========================
rand        ``env.action_space.sample()``                          :mod:`ha_planner.methods`
bc          pixel goal-conditioned behaviour cloning (MSE)         :mod:`.bc`, :mod:`.offline_rl`
iql         pixel goal-conditioned implicit Q-learning (Eq. 1-3)   :mod:`.iql`, :mod:`.offline_rl`
mpc         CEM over the dSLATE dynamics in slot space             :mod:`.mpc`, :mod:`.cem`
mgs         monolithic graph search over whole entity-set states   :mod:`.mgs`
==========  =====================================================  ==========================

Goal relabelling for BC/IQL is :mod:`.relabel`. Each of ``bc``, ``iql``, ``mpc`` and ``mgs``
registers itself with :func:`ha_planner.methods.register_method` when imported (the harness
imports them lazily by name), and torch is imported only by the modules that need it, so the
planner core stays numpy/scipy. ``ha baseline train`` / ``ha baseline build-mgs`` prepare the
checkpoints and graphs (:mod:`ha_planner.cli_baseline`).
"""
from __future__ import annotations

__all__ = ["BASELINES"]

#: the baseline method names, in the order of the paper's tables
BASELINES = ("rand", "mpc", "mgs", "iql", "bc")
