"""topotraj.cli."""
