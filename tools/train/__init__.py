"""Training of the collision classifier (``python -m tools.train``)."""
