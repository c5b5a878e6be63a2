"""ROS 1 / ROS 2 bags -> the project's MCAP recording (``python -m tools.import_bag``)."""
