"""Hardware boundary: one Protocol per device kind (robot, force sensor) and implementations.

Empty until the worker arrives; imports ``core`` only.
"""
