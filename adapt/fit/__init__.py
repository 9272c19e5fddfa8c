"""Adaptation of the prototype to a scan (Zhang, Sim & Tan section 4): the global alignment
from landmarks, the relief points on the lips, the local fit by ray casting."""
