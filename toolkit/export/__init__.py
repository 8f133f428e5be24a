"""Exporters of recordings, samples and predictions to formats other tools open (Foxglove MCAP)."""
