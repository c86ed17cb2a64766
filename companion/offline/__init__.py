"""The offline side of the companion: the closed-loop simulator against the bundled plant, the
benchmarks, reports, plots and metrics. The only part of ``companion`` allowed to import ``sitl``."""
