"""E2E test vectors: one frame per message, built from fixed physical values.

``hil dbc --vectors`` prints them and docs/bus-contract.md lists them; the tests check both
against an independent CRC-8H2F, so a change to the DBC or the codec that changes a byte on the
wire cannot go unnoticed.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.canbus.codec import Codec
from hil.canbus.contract import BusContract

# Physical values per message, and the counter that selects the data ID. The names are spelled
# out, not taken from hil.canbus.bus_facts: a renamed signal must change these vectors.
EXAMPLES: dict[str, tuple[int, dict[str, float]]] = {
    "DamperCmd": (0, {"DamperCurrentFL_A": 0.5, "DamperCurrentFR_A": 1.25,
                      "DamperCurrentRL_A": 2.0, "DamperCurrentRR_A": 0.0}),
    "ImuAccel": (1, {"AccelX_mps2": 0.1, "AccelY_mps2": -0.2, "AccelZ_mps2": 9.81}),
    "ImuRate": (2, {"RateX_dps": 1.5, "RateY_dps": -3.0, "RateZ_dps": 0.25}),
    "WheelSpeeds": (3, {"WheelSpeedFL_mps": 13.89, "WheelSpeedFR_mps": 13.9,
                        "WheelSpeedRL_mps": 13.88, "WheelSpeedRR_mps": 13.91}),
    "SuspensionTravel": (9, {"TravelFL_mm": 12.5, "TravelFR_mm": -30.25, "TravelRL_mm": 0.0,
                             "TravelRR_mm": 101.0}),
    "PredHeave": (4, {"Heave_0_3Hz_dB": -12.5, "Heave_3_8Hz_dB": -20.0,
                      "Heave_8_15Hz_dB": -31.25, "Heave_15_20Hz_dB": -40.0}),
    "PredPitch": (5, {"Pitch_0_3Hz_dB": -30.0, "Pitch_3_8Hz_dB": -35.5,
                      "Pitch_8_15Hz_dB": -42.0, "Pitch_15_20Hz_dB": -50.0}),
    "PredRoll": (6, {"Roll_0_3Hz_dB": -28.0, "Roll_3_8Hz_dB": -33.0,
                     "Roll_8_15Hz_dB": -45.5, "Roll_15_20Hz_dB": -55.0}),
    "PredStatus": (7, {"PredValid": 1, "ReasonStaleInput": 0, "ReasonInputE2EError": 0,
                       "ReasonDegraded": 0, "ReasonModelSwapping": 0, "ReasonSaturated": 0,
                       "ReasonWarmingUp": 0, "ReasonInputOutOfRange": 0, "ReasonInputStuck": 0,
                       "ReasonInputSaturated": 0, "ReasonInputTiming": 0, "ReasonStopping": 0,
                       "ModelVersion": 1,
                       "GateLevel": 0.8, "Horizon_ms": 500, "InputCounter": 5}),
    "DamperStatus": (8, {"DamperMode": 2, "FaultPredStale": 0, "FaultPredE2E": 0,
                         "FaultPredInvalid": 0, "FaultImuLost": 0, "FaultImuE2E": 0,
                         "FaultWheelSpeedLost": 0, "FaultActuator": 0, "FaultInternal": 0,
                         "ModeTransitions": 3}),
    "PredHeartbeat": (15, {"PredictorState": 1, "Uptime_s": 3600}),
}


@dataclass(frozen=True, slots=True)
class Vector:
    name: str
    frame_id: int
    counter: int
    data_id: int
    values: dict[str, float]
    data: bytes

    def as_dict(self) -> dict[str, object]:
        return {"message": self.name, "frame_id": self.frame_id, "counter": self.counter,
                "data_id": self.data_id, "values": self.values, "data": self.data.hex().upper()}


def e2e_vectors(contract: BusContract) -> list[Vector]:
    codec = Codec(contract)
    out = []
    for name, (counter, values) in EXAMPLES.items():
        if name not in contract.messages:
            continue
        spec = contract.message(name)
        data = bytes(codec.encode(name, values, counter).message.data)
        out.append(Vector(name, spec.frame_id, counter, spec.data_ids[counter], values, data))
    return out
