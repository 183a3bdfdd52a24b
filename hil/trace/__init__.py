"""CAN traces: drives as CAN logs in the standard formats, timing-accurate replay, recording,
and the evaluation of a recorded bench run (docs/traces.md)."""
