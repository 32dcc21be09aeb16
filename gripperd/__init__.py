"""gripperd: real-time LQG force control of the FemtoTools FT-G100 microgripper."""

__version__ = "0.1.0"
