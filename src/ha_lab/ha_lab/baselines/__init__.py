"""The paper's five baselines (Appendix C), run through the same harness as HA (``ha eval``).

==========  =====================================================  ==========================
method      what it is                                             module
==========  =====================================================  ==========================
rand        ``env.action_space.sample()``                          :mod:`ha_lab.eval.methods`
bc          pixel goal-conditioned behaviour cloning (MSE)         :mod:`.offline_rl`
iql         pixel goal-conditioned implicit Q-learning (Eq. 1-3)   :mod:`.offline_rl`
mpc         CEM over the dSLATE dynamics in slot space             :mod:`.mpc`, :mod:`.cem`
mgs         monolithic graph search over whole entity-set states   :mod:`.mgs`
==========  =====================================================  ==========================

Goal relabelling for BC/IQL is :mod:`.relabel`. The one method table,
:data:`ha_lab.eval.methods.METHODS`, names each baseline's builder (``build_bc``,
``build_iql``, ``build_mpc``, ``build_mgs``), which the harness imports on first use; torch is
imported only by the modules that need it, so the planner core stays numpy/scipy. ``ha baseline
train`` / ``ha baseline build-mgs`` prepare the checkpoints and graphs
(:mod:`ha_lab.cli.baseline`); :mod:`.report` lays the results next to the paper's tables.
"""
