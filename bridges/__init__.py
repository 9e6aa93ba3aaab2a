"""The bridges: the instrument in other tools' terms, both ways.

Foxglove (live and recorded, with the instrument's 3D model), ROS 2 out (the state as
``sensor_msgs/JointState`` and CRTK's messages) and in (CRTK clients and ROS controllers
driving the instrument through a master of their own). They sit above the console (they
watch through its :class:`~flexbridge.console.watch.Watch`) and, where they command the
instrument, above the master's runtime (a bridge that drives is a master, with the
master's own limits and token).
"""
