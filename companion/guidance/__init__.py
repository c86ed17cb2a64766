"""What the companion flies: trajectories with their derivatives (:mod:`.trajectory`) and missions
(takeoff, trajectory, land; validated against a geofence before arming: :mod:`.mission`). Pure."""
