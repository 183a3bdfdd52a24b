"""``hil train``'s overrides (the training itself: tests/test_model_train.py; every documented
train command, shortened with these flags: tests/test_docs_run.py)."""

from __future__ import annotations

import pytest

from tests.cli_run import run_cli


@pytest.mark.parametrize("flag", ["--samples", "--val-samples"])
def test_a_sample_count_below_one_is_refused_naming_the_flag(capsys, flag):
    rc, _, err = run_cli(capsys, "train", "configs/pigcnn.toml", flag, "0")
    assert rc == 1
    assert f"{flag} must be at least 1, got 0" in err
