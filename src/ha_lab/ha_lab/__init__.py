"""The lab around HA: everything that runs experiments on the four packages, none of which needs
it.

* ``eval/``: the evaluation harness, the method table, entity sources, result rows, plots;
* ``baselines/``: the paper's baselines (Appendix C);
* ``reports/``: the README's results tables and the comparisons with the paper's tables;
* ``budget/``: the error budget, a benchmark tool (``benchmarks/bench_error_budget.py``);
* ``cli/``: the ``ha`` command, its lab subcommands and the ROS stack runner;
* ``shipped``: where the baselines' trained checkpoints live (``data/baselines/``).
"""
