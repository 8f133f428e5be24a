"""topotraj.toolkit."""
