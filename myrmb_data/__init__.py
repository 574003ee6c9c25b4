"""MyRMB: image quality via robotic manipulation behaviours."""

__version__ = "0.1.0"
