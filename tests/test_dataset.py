"""Dataset plan, balancing, split and store, on a small build."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.dataset import Dataset, DatasetPlan, plan_runs
from hil.dataset.build import build_dataset, transient_mask
from hil.dataset.plan import CATEGORIES
from hil.errors import HilError, InputFileError

SMALL = DatasetPlan(runs=6, run_duration_s=12.0, seed=5)


@pytest.fixture(scope="module")
def small(small_dataset_path) -> Dataset:
    dataset = Dataset.open(small_dataset_path)
    assert dataset.manifest["plan"] == json.loads(json.dumps(SMALL.as_dict()))  # same plan
    return dataset


def test_full_plan_follows_the_seed() -> None:
    specs = plan_runs(DatasetPlan())
    assert len(specs) == 96
    for category in CATEGORIES:
        members = [s for s in specs if s.category == category]
        assert len(members) == 32
        assert sum(s.split == "val" for s in members) == round(32 * 0.2)
    speeds = [v for s in specs for _, v in s.scenario.speed.points]
    assert min(speeds) >= 30.0 and max(speeds) <= 100.0
    masses = [s.scenario.total_mass_kg for s in specs]
    assert min(masses) >= 4500.0 and max(masses) <= 6500.0
    random_classes = {s.scenario.road_class for s in specs if s.category == "random_road"}
    assert random_classes == {"C", "D"}
    assert any(len(s.scenario.speed.points) > 1 for s in specs)  # some runs change speed
    for s in specs:
        kinds = {ob.kind for ob in s.scenario.obstacles}
        assert kinds <= {"bump"}  # potholes are held out for the test tracks
        sides = {ob.side for ob in s.scenario.obstacles}
        if s.category == "symmetric_bumps":
            assert sides == {"both"}
        elif s.category == "single_sided_bumps":
            assert sides <= {"left", "right"} and sides
        heights = [ob.height_m for ob in s.scenario.obstacles]
        assert all(0.02 <= h <= 0.12 for h in heights)


def test_plan_is_deterministic_and_seeded() -> None:
    a = [s.scenario for s in plan_runs(DatasetPlan(seed=1))]
    b = [s.scenario for s in plan_runs(DatasetPlan(seed=1))]
    c = [s.scenario for s in plan_runs(DatasetPlan(seed=2))]
    assert a == b
    assert a != c


def test_split_is_by_whole_run(small: Dataset) -> None:
    train_runs = set(small.run_of(small.train_index).tolist())
    val_runs = set(small.run_of(small.val_index).tolist())
    assert train_runs and val_runs
    assert not train_runs & val_runs
    assert not set(small.train_index.tolist()) & set(small.val_index.tolist())
    for run in small.manifest["runs"]:
        assert (run["index"] in val_runs) == (run["split"] == "val")


def test_kept_samples_are_valid_all_transients_and_a_tenth_of_the_rest(small: Dataset) -> None:
    kept = np.zeros(len(small.valid), dtype=bool)
    kept[small.train_index] = True
    kept[small.val_index] = True
    assert np.all(small.valid[kept])
    assert np.all(kept[small.transient])  # every transient sample is kept
    steady = small.valid & ~small.transient
    share = kept[steady].mean()
    assert 0.07 < share < 0.13  # the seed's 10 %, binomial scatter on a few thousand samples
    assert np.all(np.isfinite(small.targets[small.valid]))
    assert np.all(small.targets[small.valid] >= 0)


def test_arrays_line_up_with_the_manifest(small: Dataset) -> None:
    m = small.manifest
    assert small.signals.shape == (m["rows"], 10)
    assert small.targets.shape == (m["rows"], 3, 4)
    assert small.n_runs == SMALL.runs
    assert m["rows"] == SMALL.runs * 12.0 * 500
    assert m["kept_samples"] == len(small.train_index) + len(small.val_index)
    # Gravity on the IMU z column, and wheel speeds within the planned speed range.
    assert np.mean(small.signals[:, 2]) == pytest.approx(9.80665, abs=0.05)
    speed = small.signals[:, 6:10]
    assert speed.min() > 30 / 3.6 * 0.9 and speed.max() < 100 / 3.6 * 1.1


def test_bump_runs_are_more_transient_than_random_roads(small: Dataset) -> None:
    runs = small.manifest["runs"]
    share = {
        category: np.mean([r["transient"] / r["valid"] for r in runs if r["category"] == category])
        for category in CATEGORIES
    }
    assert share["symmetric_bumps"] > share["random_road"]
    assert share["single_sided_bumps"] > share["random_road"]


def test_all_valid_rows_cover_whole_runs(small: Dataset) -> None:
    rows = small.all_valid_rows("val")
    assert np.all(small.valid[rows])
    assert set(small.run_of(rows).tolist()) == set(small.split_runs("val"))
    assert set(small.val_index.tolist()) <= set(rows.tolist())
    assert len(rows) == sum(r["valid"] for r in small.manifest["runs"] if r["split"] == "val")


def test_changing_the_split_share_keeps_every_road() -> None:
    a = plan_runs(DatasetPlan(seed=3, validation_share=0.2))
    b = plan_runs(DatasetPlan(seed=3, validation_share=0.3))
    assert [s.scenario for s in a] == [s.scenario for s in b]
    assert [s.split for s in a] != [s.split for s in b]


def test_transient_mask_marks_event_neighbourhood() -> None:
    t = np.arange(1000) / 100.0
    targets = np.ones((1000, 3, 4), np.float32)
    valid = np.ones(1000, bool)
    mask = transient_mask(t, [5.0], targets, valid, (-0.5, 1.0), 6.0)
    assert mask[(t >= 4.0) & (t <= 5.5)].all()
    assert not mask[(t < 3.99) | (t > 5.51)].any()
    targets[800:810] *= 10.0  # +10 dB, above the 6 dB rule
    mask = transient_mask(t, [], targets, valid, (-0.5, 1.0), 6.0)
    assert mask[800:810].all() and mask.sum() == 10


def test_refuses_to_overwrite_and_leaves_nothing_half_built(tmp_path) -> None:
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(HilError, match="exists"):
        build_dataset(out, SMALL)
    assert (out / "keep.txt").read_text() == "mine"
    assert not (tmp_path / "ds.building").exists()


def test_open_rejects_a_folder_that_is_not_a_dataset(tmp_path) -> None:
    with pytest.raises(InputFileError, match=r"manifest\.json"):
        Dataset.open(tmp_path)


def test_plan_validation() -> None:
    with pytest.raises(ValueError, match="steady_keep"):
        DatasetPlan(steady_keep=0.0)
    with pytest.raises(ValueError, match="runs"):
        DatasetPlan(runs=2)
