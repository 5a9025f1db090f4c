"""Live acquisition: an Impinj reader over LLRP (sllurp), an iRobot Create 2 base
(pycreate2), ``tagorder survey``, and loopback emulators of both.

Modules: :mod:`~tagorder.acquire.reader` (LLRP client, report conversion),
:mod:`~tagorder.acquire.reader_emulator` and :mod:`~tagorder.acquire.llrp` (the emulated
reader and its binary framing), :mod:`~tagorder.acquire.livescene` (the simulator driven
live), :mod:`~tagorder.acquire.robot` (Create 2 client, odometry),
:mod:`~tagorder.acquire.robot_emulator` (Open Interface on a pseudo-terminal),
:mod:`~tagorder.acquire.survey` (the survey loop and the incremental bundle writer),
:mod:`~tagorder.acquire.commands` (the CLI commands).
"""
