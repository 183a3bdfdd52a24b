"""Model cards (hil.model.card): a NON-CAUSAL card (the paper's right-hand buffer) is
refused by the model runner, the one place every serving path loads a model through."""

from __future__ import annotations

import pytest

from hil.errors import InputFileError
from hil.model.bundled import default_model_card
from hil.model.card import read_card, refuse_non_causal
from hil.model.runner import ModelRunner
from tests.onnx_models import non_causal_copy


def test_a_causal_card_passes_and_a_buffered_one_is_one_line_naming_file_and_reason(
        tmp_path) -> None:
    refuse_non_causal(read_card(default_model_card()), default_model_card(), "hil export")
    card = non_causal_copy(tmp_path / "paper")
    with pytest.raises(InputFileError) as exc:
        refuse_non_causal(read_card(card), card, "hil export")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{card}: hil export refuses a NON-CAUSAL")
    assert "0.5 s right-hand buffer" in msg and "cannot run on a live bus" in msg


@pytest.mark.parametrize("backend", ["onnxruntime", "torch"])
def test_the_runner_refuses_a_non_causal_card_on_either_backend(tmp_path, backend) -> None:
    card = non_causal_copy(tmp_path / "paper")
    with pytest.raises(InputFileError, match="NON-CAUSAL") as exc:
        ModelRunner(card, backend=backend)
    assert str(exc.value).startswith(str(card)) and "\n" not in str(exc.value)


def test_a_card_that_only_says_it_is_not_causal_is_refused_too(tmp_path) -> None:
    card = read_card(default_model_card())
    card["causal"] = False
    with pytest.raises(InputFileError, match="its card says it is not causal"):
        refuse_non_causal(card, "x/model.json", "the model runner")
