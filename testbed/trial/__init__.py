"""The hardware-in-the-loop trial: learner decisions flown by the emulated lab, recorded.

- :mod:`testbed.trial.session`: one trial run in a run folder (plant, recorder, summary, the
  landing after a stop, the learned policy saved), as ``testbed trial`` runs it;
- :mod:`testbed.trial.run`: episodes, training and the summary figures of a trial;
- :mod:`testbed.trial.flight`: the flight loop of one discrete step (physics, mocap, filters, PD);
- :mod:`testbed.trial.paths`: collision-free waypoint schedules between cells;
- :mod:`testbed.trial.plots`: the trial's figures.
"""
