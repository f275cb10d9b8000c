"""PD gain tuning: designs from specs flown as step responses in the full simulated loop.

- :mod:`testbed.tuning.flights`: step flights and gain sweeps;
- :mod:`testbed.tuning.plots`: Bode, step-response and sweep figures.
"""
