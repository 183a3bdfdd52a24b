"""The ECU's configuration: configs/ecu.toml is the defaults, flags override, every bad key
is one line naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.errors import InputFileError
from sim_ecu.config import EcuConfig, load_config
from sim_ecu.modes import DamperMode

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_file_lists_the_defaults():
    assert load_config(ROOT / "configs/ecu.toml") == load_config(None)
    assert load_config(None).requested is DamperMode.PREVIEW


def test_flags_override_the_node_and_the_sub_tables():
    cfg = load_config(None).with_overrides({"mode": "skyhook", "cycle_ms": 2.5,
                                            "modes.prediction_timeout_s": 0.1,
                                            "control.skyhook_ns_per_m": 5000.0,
                                            "channel": None})
    assert cfg.modes.requested is DamperMode.SKYHOOK and cfg.cycle_s == 0.0025
    assert cfg.modes.prediction_timeout_s == 0.1 and cfg.control.skyhook_ns_per_m == 5000.0
    assert cfg.channel == "vcan0"  # None: not given


@pytest.mark.parametrize("text, message", [
    ("[ecu]\nmode = 'groundhook'\n", "mode 'groundhook' is not one of passive, skyhook"),
    ("[ecu]\ncycle = 5\n", "unknown key 'cycle'"),
    ("[ecu]\ncycle_ms = -1\n", "cycle_ms must be a positive number"),
    ("[ecu.control]\nskyhook_gain = 3\n", "[ecu.control] unknown key 'skyhook_gain'"),
    ("[ecu.control]\npassive_current_a = 5.0\n", "[ecu.control] passive_current_a must lie"),
    ("[ecu.modes]\nimu_timeout_s = 0\n", "[ecu.modes] imu_timeout_s must be a positive"),
    ("[ecu.damper]\nlag_s = -1\n", "[ecu.damper] damper: lag_s = -1 must not be negative"),
    ("[ecu.wheels]\nx = 1\n", "unknown table [ecu.wheels]"),
    ("[daemon]\ncycle_ms = 5\n", "unknown table or key 'daemon' (only [ecu])"),
    ("[ecu]\nimu_position_m = [1, 2]\n", "imu_position_m must be three numbers"),
    ("[ecu]\ninterface = 'nope'\n", "interface 'nope' is not a python-can interface"),
])
def test_bad_keys_are_one_line_naming_the_file(tmp_path, text, message):
    path = tmp_path / "ecu.toml"
    path.write_text(text)
    with pytest.raises(InputFileError) as info:
        load_config(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value)
    assert "\n" not in str(info.value)


def test_control_limits_must_lie_within_the_dampers():
    with pytest.raises(InputFileError, match="must lie within the damper's"):
        EcuConfig().with_overrides({"damper.current_max_a": 1.0})
