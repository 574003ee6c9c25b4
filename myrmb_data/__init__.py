"""MyRMB: image quality via robotic manipulation behaviours."""

__version__ = "0.2.0"
