"""Hardware boundary: one Protocol per device kind (robot, force sensor) and implementations.

:mod:`.base` holds the Protocols (and the optional capabilities a worker may check for by
type: fault injection, a simulated part, a robot that paces itself), :mod:`.ur` the Universal
Robots arm over RTDE, :mod:`.netft` the ATI Net F/T sensor, :mod:`.sim` the simulated cell.
The worker chooses them from the cell file; imports ``core`` only.
"""
