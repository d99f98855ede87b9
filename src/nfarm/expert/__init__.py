"""The expert: the resolution-complete grid planner and its search."""
