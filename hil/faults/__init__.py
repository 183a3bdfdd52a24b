"""Fault injection on purpose: a DBC-driven injector for the sensor and predictor traffic
(:mod:`hil.faults.spec`, :mod:`hil.faults.injector`), a bus that applies it
(:mod:`hil.faults.bus`), and a monitor that times the daemon's and the ECU's reaction
(:mod:`hil.faults.monitor`)."""
