"""Odometry calibration: the bidirectional square and calibration from driving."""
