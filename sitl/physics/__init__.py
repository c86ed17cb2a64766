"""The simulated world, pure: the airframe's truth (:mod:`.airframe`), the plant of paper eq. 7 and the
rigid body (:mod:`.plant`), the plus-frame mixer (:mod:`.mixer`), the disturbance library
(:mod:`.disturbance`) and the one stepping loop that both the SITL and the offline simulator use
(:mod:`.stepping`). numpy and the standard library only; checked strict by mypy."""
