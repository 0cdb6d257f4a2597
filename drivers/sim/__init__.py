"""The simulated cell: a UR-like position servo (:mod:`.servo`), the arm (:mod:`.robot`), the
wrist sensor with gravity, noise and bias (:mod:`.sensor`), the spring part and the devices
the worker drives (:mod:`.devices`), and the fault drills (:mod:`.faults`).

Imports ``core`` only; no I/O and no threads, so a simulation can run faster than real time
on a virtual clock.
"""
