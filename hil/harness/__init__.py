"""The harness: applications that put the nodes together. The closed loop (the simulator
as plant, the daemon and the ECU on one bus), ``hil demo`` and the bus demo, the soak, the
benches, the fault table and the restart bench. It may import the library (``hil``), both
nodes (``service``, ``sim_ecu``) and itself; only ``hil.cli`` imports it."""
