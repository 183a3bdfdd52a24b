"""The fixed short run a bundled model is checked against (``reference.json`` beside it):
kept apart from :mod:`hil.model.bundled`, which the daemon imports, because it needs the
simulator and the evaluation."""

from __future__ import annotations

from pathlib import Path

#: The fixed short run a bundled model is checked against (fast: 14 s of Track B, one
#: bump crossing).
REFERENCE_RUN = {"track": "track_b", "speed_kmh": 60.0, "total_mass_kg": 5500.0,
                 "duration_s": 14.0, "stride": 20}


def reference_predictions(card_path: str | Path) -> dict:
    """Predictions of a model on :data:`REFERENCE_RUN`, and that run's targets."""
    import numpy as np

    from hil.model.checkpoint import load_model
    from hil.model.evaluate import evaluate_drive
    from hil.model.features import FeatureConfig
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
