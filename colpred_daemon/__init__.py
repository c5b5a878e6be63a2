"""colpred-daemon: NMPC with a deep collision predictor on depth images, as a MAVLink daemon."""
__version__ = "0.1.0"
