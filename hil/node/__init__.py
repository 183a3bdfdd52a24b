"""What every bus node needs to receive: a listener that decodes and stores input frames in
time-stamped rings (:mod:`hil.node.inputs`) and the IMU's samples aligned onto their own
clock by alive counter (:mod:`hil.node.align`). The predictor daemon (``service``) and the
damper ECU (``sim_ecu``) both build on it and on nothing of each other."""
