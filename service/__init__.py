"""The real-time daemon (``hil run``) and its HTTP API.

Empty until the daemon issue lands; it will build on :mod:`hil.canbus` (bus factory, codec,
receiver), :mod:`hil.clock` and :mod:`hil.ratekeeper`.
"""
