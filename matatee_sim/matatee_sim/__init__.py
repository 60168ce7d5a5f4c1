"""MA-TEE simulation: sim node (magnet physics in place of all hardware) and bag replay."""
