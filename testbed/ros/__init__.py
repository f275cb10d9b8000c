"""The testbed as a member of a lab's ROS 1 graph.

- :mod:`testbed.ros.environment`: how the venv finds rospy (the only way in to it);
- :mod:`testbed.ros.master`: a private ``roscore`` on a free port;
- :mod:`testbed.ros.navdata`: ``ardrone_autonomy/Navdata`` under its real name and md5;
- :mod:`testbed.ros.topics`: per-UAV topic names from the replay topic-map format;
- :mod:`testbed.ros.serve_node`: the simulated lab published as the lab's drivers do
  (``testbed serve``); :mod:`testbed.ros.serve_session`: one serve run (master, checks,
  run folder, summary); :mod:`testbed.ros.wire`: its messages as ROS 1 wire bytes;
- :mod:`testbed.ros.plant`, :mod:`testbed.ros.safety`: the trial's plant on ROS and its
  safety rules (``testbed trial --plant ros``).

Nothing here imports rospy at import time: importing :mod:`testbed.ros` works without ROS.
"""
