"""Pure numerics for polishcell, in SI units: no I/O, no threads, no other package imports.

Modules: ``poses`` (rotations, UR pose format), ``bezier``, ``arclength``, ``profile`` (hexic),
``timing`` (u of s), ``orientation`` (SQUAD) and ``planner`` (the paper's Algorithm 1).
"""
