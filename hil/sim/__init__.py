"""Full-vehicle ride simulator: roads, vehicle model, sensors, scenarios.

It is the training-data source, the test-track generator and, with the damper ECU,
the plant of the closed loop. ``hil sim SCENARIO --out FILE`` runs one scenario.
"""
