"""Live view: the lab in Foxglove while it flies, and the same 3-D scene in the bags.

:mod:`testbed.live.scene` builds the scene as plain data; :mod:`testbed.live.server` streams it
to Foxglove; :mod:`testbed.live.markers` writes it into bags (MarkerArray, TFMessage).
"""
