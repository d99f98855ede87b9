"""The world: the task's rules and geometry, its scenarios, sensor noise, the guarded file readers and writers."""
