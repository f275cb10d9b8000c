"""The PyBullet testbed.

AR.Drone 2.0 model and firmware, the lab world, trials, replay, tuning, sweeps, benchmarks and
the ``testbed`` command line.
"""

__version__ = "0.1.0"
