"""Problem builders for the paper's robots and their task errors (library code may import
these; nothing here runs an experiment).

* :mod:`~stiffopt.problems.brachiation` -- the single swing of Sect. 4 (variable or fixed
  stiffness) and the gripper error;
* :mod:`~stiffopt.problems.multiswing` -- the swing-up and two swings of Sect. 5;
* :mod:`~stiffopt.problems.hopping` -- the passive gait, the one-cycle problem of Sect. 6
  and event-based running with its task errors (hops, falls, gait resumed).
"""
