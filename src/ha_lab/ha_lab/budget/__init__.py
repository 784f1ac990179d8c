"""The error budget (issue #26), a benchmark tool: dSLATE control scored step by step against
oracle control on the same simulator states (``benchmarks/bench_error_budget.py`` writes the
tables). Both read Alg. 2's stages from ``HAPolicy.explain``, the body that acts.

* :mod:`.attribution`: a step in object terms (:class:`~.attribution.View`) and the first stage
  that differs (:func:`~.attribution.attribute`);
* :mod:`.episodes`: the agent that acts as dSLATE and scores each step, and one table cell.
"""
