"""Replay of a recorded bag through the testbed's pipeline (:mod:`testbed.replay.pipeline`)."""
