"""The second half of tests/test_docs_run.py's workflows (the README's and docs' command
lines, run as a reader would), in a file of its own so that a second pytest-xdist worker
runs it beside the first half."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.test_docs_run import SECOND_HALF, run_workflow, work  # noqa: F401 (the fixture)

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


@pytest.mark.parametrize("name", SECOND_HALF)
def test_docs_workflow_runs(name: str, work: Path) -> None:  # noqa: F811
    run_workflow(name, work)
