"""The closed loop: the simulator as plant, the predictor daemon and the damper ECU."""
