"""
Hardware side of wmr_backstepping, free of ROS.

``protocol`` and ``rosarduino`` are the two wire codecs, ``link`` the serial
link that runs them over pyserial, ``emulator`` an emulated Arduino that speaks
both over a pty or TCP.
"""
