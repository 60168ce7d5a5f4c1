"""The simulator's world: exact finite-magnet physics (deliberately not the estimator's models),
the probe's dynamics in the esophagus, sensor error sources, paths and scenarios."""
