"""Planning: cleaning points -> lamp poses -> ordered, collision-free, timed joint trajectory.

In progress (issue 4): ``robot`` (the UR10e from its DH parameters in Pinocchio, with lamp,
camera and collision capsules) and ``ordering`` (zigzag and TSP) exist; IK, collision
checking, OMPL paths and time parameterisation are to come.
"""
