"""Calibration: the array's sensors (affine model, fitted from a sweep of the actuator or live
against it), the capsule's magnet, the actuator's pose chain on the arm, and the calibration
file that carries the results."""
