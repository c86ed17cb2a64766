"""The SITL's autopilot, pure: mode logic (:mod:`.modes`: arming, offboard protocol, failsafes, landing)
separate from its control loops (:mod:`.control`: position/velocity and attitude/rate cascades)."""
