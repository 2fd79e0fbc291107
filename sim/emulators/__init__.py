"""Device emulators: the real devices as our drivers meet them, each following the device's own
rules (named at their source in each module), apart from the simulated backends of ``sim/``.

- :mod:`~nfdrive.sim.emulators.autopilot`: an ArduPilot Rover autopilot over MAVLink (UDP/TCP
  on 127.0.0.1), its own process;
- :mod:`~nfdrive.sim.emulators.can_devices`: CiA 402 drives, the differential base of two of
  them and a CAN range ring, on a python-can bus;
- :mod:`~nfdrive.sim.emulators.can_arm`: the 7-DOF arm of seven CiA 402 joint drives in CSP.

Each runs in the test process or as its own (``python -m nfdrive.sim.emulators.<name>``) and
reads a service config with the one config loader (:func:`nfdrive.runtime.config.load_config`).
They may import the simulated world (``sim/``) and the drivers' protocol helpers, never the
service.
"""
