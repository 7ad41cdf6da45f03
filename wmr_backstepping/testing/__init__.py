"""
Stand-ins for what a test or a trial without hardware needs: the robot, its MCU, the network.

The emulated Arduino (``emulator``, ``emulated_robot``, ``mcu_*``: the firmware's protocols
and a wheel model, in Python), the compiled firmware in simavr (``simulated_mcu``) and two
network namespaces joined by a link to shape (``netlab``). No node imports them; the tools
that stand in for a robot or a network (``emulated_arduino``, ``split_run``), the tests and
the benchmarks do.
"""
