"""``hil export`` refuses a NON-CAUSAL model (the paper's buffered features) in one line,
before it writes anything."""

from __future__ import annotations

from tests.cli_run import run_cli
from tests.onnx_models import non_causal_copy


def test_export_refuses_a_non_causal_model_in_one_line(capsys, tmp_path) -> None:
    card = non_causal_copy(tmp_path / "paper")
    out = tmp_path / "out"
    rc, stdout, err = run_cli(capsys, "export", str(card), "--out", str(out))
    assert rc == 1 and not stdout and err.count("\n") == 1
    assert str(card) in err and "NON-CAUSAL" in err and "live bus" in err
    assert not out.exists()
