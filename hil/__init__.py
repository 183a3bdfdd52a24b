"""PI-GCNN CAN-bus hardware-in-the-loop service: the core library and the ``hil`` command line."""

__version__ = "0.1.0"
