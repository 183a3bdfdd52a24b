"""The model the daemon loads by default (``model.json`` + ``model.pt`` + ``model.onnx``).

Reproduce it with ``hil dataset --out data/train && hil train configs/pigcnn-cpu.toml``
(docs/model.md has the figures of the shipped one).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from hil.errors import HilError


def default_model_card() -> Path:
    card = Path(str(resources.files("hil.model.bundled") / "model.json"))
    if not card.is_file():
        raise HilError(f"no bundled model at {card} (train one: hil train configs/pigcnn-cpu.toml)")
    return card


#: The fixed short run a bundled model is checked against (fast: 14 s of Track B, one
#: bump crossing).
REFERENCE_RUN = {"track": "track_b", "speed_kmh": 60.0, "total_mass_kg": 5500.0,
                 "duration_s": 14.0, "stride": 20}


def reference_predictions(card_path: str | Path) -> dict:
    """Predictions of a model on :data:`REFERENCE_RUN`, and that run's targets."""
    import numpy as np

    from hil.model.evaluate import evaluate_drive
    from hil.model.features import FeatureConfig
    from hil.model.train import load_model
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario
    model, card = load_model(card_path)
    run = REFERENCE_RUN
    scenario = load_scenario(run["track"]).with_overrides(
        speed_kmh=run["speed_kmh"], total_mass_kg=run["total_mass_kg"],
        duration_s=run["duration_s"])
    models = {"model": (model, FeatureConfig.from_dict(card["features"]))}
    result = evaluate_drive(simulate(scenario), models, stride=run["stride"])
    return {"run": run, "rows": result.rows.tolist(),
            "prediction": np.round(result.predictions["model"], 6).tolist(),
            "target": np.round(result.target, 6).tolist()}
