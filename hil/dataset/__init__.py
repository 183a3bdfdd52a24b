"""Training datasets: simulated runs, their target energies, balancing and the split.

``hil dataset --out DIR`` builds one (:mod:`hil.dataset.build`); :class:`Dataset`
(:mod:`hil.dataset.store`) opens it memory-mapped.
"""

from hil.dataset.plan import DatasetPlan, RunSpec, plan_runs
from hil.dataset.store import Dataset

__all__ = ["Dataset", "DatasetPlan", "RunSpec", "plan_runs"]
