"""The simulated MR-damper ECU (``hil ecu``).

Empty until the damper-ECU issue lands; its frames (DamperCmd, DamperStatus) are already part
of the bus contract in ``dbc/pigcnn_bus.dbc``.
"""
