"""Sweeps: a grid of runs over scenario keys and seeds, on a process pool or Ray.

- :mod:`testbed.sweep.spec`: the sweep file and its plan;
- :mod:`testbed.sweep.backends`: where the runs execute;
- :mod:`testbed.sweep.table`: the results table and its figures.
"""
