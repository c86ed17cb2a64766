"""The shared kernel, standard library only: frame and quaternion math (:mod:`.frames`), the typed
config schema (:mod:`.schema`), config files and the bundled configs (:mod:`.configfile`), and the
typed records that the simulator, the flight, plots and metrics share (:mod:`.records`)."""
