"""Evaluation of the collision classifier (``python -m tools.evaluate``)."""
