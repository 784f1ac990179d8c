"""Evaluation only (``ha eval``, ``ha baseline``; no node imports this): the harness
(:mod:`.harness`, the paper's protocol, configured by :mod:`.config`), the one method table
(:mod:`.methods`), entity sources (:mod:`.entity_sources`), the results-row schema (:mod:`.rows`),
reports and figures (:mod:`.report`, :mod:`.plots`) and the synthetic grid world the tests and
benchmarks build graphs on (:mod:`.synthetic`)."""
