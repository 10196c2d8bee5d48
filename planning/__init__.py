"""Planning: cleaning points -> lamp poses -> ordered, collision-free, timed joint trajectory.

``robot`` (the UR10e from its DH parameters in Pinocchio, with lamp, camera and collision
capsules), ``waypoints`` (lamp poses on the normals), ``ordering`` (zigzag, TSP), ``ik``
(Levenberg-Marquardt with the free lamp axis), ``collision`` (coal), ``paths`` (OMPL),
``timing`` (TOPPRA, Ruckig) and ``planner`` (all of it, one call). Pure computation.
"""
