"""The UR5 that carries the actuator: kinematics (FK/IK), the magnet's mount on the flange and
the joint servo, and the one limit every consumer of /actuator/command checks."""
