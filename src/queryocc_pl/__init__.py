"""QueryOcc: query-based self-supervision for 3D semantic occupancy (PyTorch Lightning)."""

__version__ = "0.1.0"
