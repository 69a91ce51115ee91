"""JSBSim aircraft as vehicles: trim, linearisation and the vehicle-file generator (``fdi-monitor model
jsbsim``), and the property plumbing the SITL's JSBSim plant shares with it.

This package is an edge, not part of the pure core: it imports ``jsbsim``; the core never imports it.
"""
