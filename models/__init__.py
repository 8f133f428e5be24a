"""topotraj.models."""
