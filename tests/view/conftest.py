"""The view's tests: a made-up rig run directory."""

from __future__ import annotations

import pytest

from ballbal.config import default_experiment, dump_experiment
from ballbal.rig.runtime.journal import Journal

from journal_rows import COLUMNS, journal_rows


@pytest.fixture()
def journaled(tmp_path):
    """A rig run directory with the journal of :func:`journal_rows.journal_rows`."""
    directory = tmp_path / "rig-run"
    directory.mkdir()
    (directory / "experiment.yaml").write_text(dump_experiment(default_experiment()))
    with Journal(directory / "journal.csv", COLUMNS, fsync_interval=None,
                 clock=lambda: 0.0) as journal:
        for row in journal_rows():
            journal.append(row)
    return directory
