"""mavform: MAVLink SITL-in-the-loop formation control (the DET fault-tolerant PPC scheme)."""

__version__ = "0.1.0"
