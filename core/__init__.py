"""Pure numerics for polishcell, in SI units: no I/O, no threads, no other package imports.

Modules: ``poses`` (rotations, UR pose format), ``bezier``, ``arclength``, ``profile`` (hexic),
``timing`` (u of s), ``orientation`` (SQUAD), ``planner`` (the paper's Algorithm 1);
``control`` (the force controllers), ``stability`` (their closed-loop check), ``job`` (a job's
phases), ``contact`` and ``gravity`` (the spring part, the tool's weight), ``metrics``,
``roughness`` and ``removal`` (how a run is judged), ``ur_kinematics`` and ``validation``.
"""
