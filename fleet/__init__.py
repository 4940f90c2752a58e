"""The fleet: CLI, scenario schema, launcher and supervisor of robot processes."""
