"""Capsule localization: least-squares initial localization (paper Sec. IV-C-2), the paper's EKF
(Sec. IV-C-3) and the team filter behind one tracker interface (tracker.py), the actuator's
field separated out (separation.py), health, validity and the pipeline localization_node runs."""
