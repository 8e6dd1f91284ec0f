"""AVGS flight software: site selection and guidance from video, behind MAVLink and camera drivers."""

__version__ = "0.1.0"
