"""Lander, gimbal, camera and ground stand-in for software- and hardware-in-the-loop runs."""
