"""
The runtime pieces shared by the pure simulator, the nodes and the analysis (no ROS).

The plant (:mod:`.plant`), the reference buffer with preview points (:mod:`.reference`),
the stamp pairing of inputs (:mod:`.pairing`), the two control stages built on them
(:mod:`.stages`) and the lock-step handshake (:mod:`.lockstep`). Each takes time as plain
seconds from its caller, so a node passes its clock and the simulator its step counter.
"""
