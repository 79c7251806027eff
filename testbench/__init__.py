"""testbench: FMI co-simulation and HIL testbench for underactuated legged robots.

Time on the bus is integer nanoseconds; signal values are float64 in SI units
(rad, rad/s, N·m, m) unless a component's docstring says otherwise.
"""

__version__ = "0.1.0"
