"""Magnet physics of the estimator and the controller: the capsule's dipole field (paper eq. 1),
the actuator's finite-cylinder field (Derby & Olbert, paper eqs. 2-13), the dipole-dipole
force and torque (paper eqs. 14-15), and the magnets' parameters."""
