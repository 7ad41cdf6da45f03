"""
Hardware side of wmr_backstepping, free of ROS.

``protocol`` and ``rosarduino`` are the two wire codecs; ``link`` is the serial
link over pyserial (reconnects, stats, the reader thread), which runs one session per
protocol (``link_wmr``, ``link_rosarduino``; shared types in ``link_types``).
``emulator`` is an emulated Arduino that speaks both over a pty or TCP, built from the
robot's physics (``emulated_robot``), one MCU mirror per protocol (``mcu_wmr``,
``mcu_rosarduino``, ``mcu_common``) and the transports (``transports``).
"""
