"""The synthetic_touch TFDS builder, the slow tier: the no-TF build in a fresh process and
tfds's own DatasetBuilderTestCase."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from cttp_jax.data import dataset as dataset_lib
from tests import paths
from tests.data_prep.builders.test_synthetic_touch import _expected_counts

pytestmark = pytest.mark.slow


_NO_TF_BUILD = textwrap.dedent("""
    import sys
    class _HideTensorFlow:
      # Makes `import tensorflow` fail exactly as if it were not installed.
      def __init__(self, finder): self.finder = finder
      def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] == 'tensorflow': return None
        return self.finder.find_spec(name, path, target)
      def __getattr__(self, attr): return getattr(self.finder, attr)
    sys.meta_path[:] = [_HideTensorFlow(f) for f in sys.meta_path]
    try:
      import tensorflow
      raise SystemExit('tensorflow is still importable')
    except ModuleNotFoundError:
      pass
    from data_prep import cli
    cli.main(['build', 'synthetic', '--config', 'tiny', '--data-dir', sys.argv[1],
              '--workers', '1'])
    assert 'tensorflow' not in sys.modules, 'the build imported TensorFlow'
    assert 'cttp_jax' not in sys.modules, 'the build imported cttp_jax'
    print('BUILT_WITHOUT_TF')
""")


def test_builds_without_tensorflow(tmp_path):
  result = subprocess.run([sys.executable, "-c", _NO_TF_BUILD, str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
  assert result.returncode == 0, result.stderr[-3000:]
  assert "BUILT_WITHOUT_TF" in result.stdout
  ds = dataset_lib.open_dataset(str(tmp_path))
  assert ds.num_examples("train") == _expected_counts()["train"]
  assert os.path.exists(os.path.join(ds.directory, "cttp_stats.json"))


def test_tfds_dataset_builder_test_case():
  """TFDS's own builder test, in its own process (it needs TensorFlow)."""
  pytest.importorskip("tensorflow")
  case = os.path.join(paths.TFDS_CASES, "synthetic_touch_case.py")
  from tests.tfds_cases import synthetic_touch_case  # pylint: disable=g-import-not-at-top
  assert synthetic_touch_case.SPLITS == _expected_counts()
  result = subprocess.run([sys.executable, "-m", "pytest", case, "-q", "-p", "no:cacheprovider"],
                          capture_output=True, text=True, timeout=900)
  assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
