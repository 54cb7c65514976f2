"""mqnav_training: training pipeline for mqnav displacement networks."""
__version__ = "0.1.0"
