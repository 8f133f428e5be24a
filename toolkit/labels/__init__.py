"""Labels: keyframes, ground truth, local route and the label rasters."""
