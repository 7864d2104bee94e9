"""experiments/common.py: the steps every study shares (its slow paths run in each study's
end-to-end test)."""

from __future__ import annotations

import os

import pytest

from experiments import common


def test_a_failed_data_build_is_named_and_leaves_no_dataset(tmp_path, capfd):
  """The build runs in a child process; its failure reaches the study as one error
  naming the dataset config and the directory."""
  with pytest.raises(SystemExit) as e:
    common.ensure_dataset(None, str(tmp_path), "no_such_preset")
  assert "'no_such_preset'" in str(e.value) and str(tmp_path / "data") in str(e.value)
  assert "no_such_preset" in capfd.readouterr().err  # The child's own error, above it.
  assert not any(f == "dataset_info.json" for _, _, fs in os.walk(tmp_path) for f in fs)


def test_provenance_names_every_dataset_the_runs_read(tmp_path):
  """A study over runs of two datasets (e.g. xlarge and xlarge_tools) names both, not the
  first alone."""

  class Dataset:  # The two attributes report_provenance reads from a PairedDataset.
    def __init__(self, directory, source):
      self.directory, self.metadata = directory, {"source": source}

  one = common.report_provenance([], 0.0, Dataset("/d/xlarge", "simulator"))
  assert one["data"] == "simulator data, /d/xlarge"
  two = common.report_provenance([], 0.0, [Dataset("/d/xlarge", "simulator"),
                                           Dataset("/d/xlarge_tools", "simulator")])
  assert two["data"] == "simulator data, /d/xlarge; simulator data, /d/xlarge_tools"
  assert "data" not in common.report_provenance([], 0.0)
