"""The benchmark suite beyond the paper (issue 15): problems defined once
(:mod:`suite.problems`, :mod:`suite.swing`), their peer formulations (:mod:`suite.ipopt`,
:mod:`suite.peers`) and the runner (:mod:`suite.run`, ``stiffopt bench --suite``)."""
