"""Synthetic worlds: scene model and files, exact clearance, warp depth renderer, seeded generators."""
