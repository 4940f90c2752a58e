"""Replaying a recording: the robots a replay rebuilds, and the privacy audit of a recording."""
