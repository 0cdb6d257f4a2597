"""Simulated devices for the polishing cell: the robot's position servo (:mod:`.servo`).

Imports ``core`` only; no I/O and no threads, so a simulation can run faster than real time.
"""
