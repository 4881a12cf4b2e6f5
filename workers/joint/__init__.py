"""Two loops on one slot, solved exactly: the joint average-cost problem (docs/model.md section 12).

The public face of a package of two modules:

``solve``
    ``solve_joint``, relative value iteration of the joint problem on e = (e1, e2) over
    the actions nobody / loop 1 / loop 2 (its ``JointSolution``), and the refusals of a
    joint problem the solver does not take (``joint_refusal``, ``JointError``).
``runs``
    ``simulate_joint``, the joint law on the channel's common random numbers
    (``paired`` differences with the schedulers), ``round_robin_regulation``, round
    robin's exact cost on one slot, and ``joint_values``, a sweep's joint channel
    variables.
"""
from workers.joint.runs import JointRuns, joint_values, paired, round_robin_regulation, simulate_joint
from workers.joint.solve import (JOINT_SPACING, MAX_JOINT_DIM, NOBODY, JointError, JointSolution, joint_memory,
                                 joint_refusal, solve_joint)

__all__ = ["JointSolution", "JointRuns", "solve_joint", "simulate_joint", "joint_values", "paired",
           "round_robin_regulation", "joint_refusal", "joint_memory", "JointError", "JOINT_SPACING",
           "MAX_JOINT_DIM", "NOBODY"]
