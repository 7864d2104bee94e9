"""TFDS's own DatasetBuilderTestCase for synthetic_touch.

Run in a separate process by tests/data_prep/builders/test_synthetic_touch_slow.py,
because it imports TensorFlow, which would change how TFDS behaves for every other
test.
DatasetBuilderTestCase reads back through tf.data, which array_record does not
support, so the case writes TFRecord; everything else is the real builder.
"""

from tensorflow_datasets import testing as tfds_testing

from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as builder_lib

# 42 grasps per tool (see test_synthetic_builder._expected_counts).
SPLITS = {"train": 600, "unseen_grasps_val": 78, "unseen_grasps_test": 78,
          "unseen_tools_val": 126, "unseen_tools_test": 126}


class SyntheticTouchTfrecord(builder_lib.Builder):
  name = "synthetic_touch_tfrecord"

  def __init__(self, **kwargs):
    kwargs.pop("file_format", None)
    super().__init__(file_format="tfrecord", **kwargs)


class SyntheticTouchTest(tfds_testing.DatasetBuilderTestCase):
  DATASET_CLASS = SyntheticTouchTfrecord
  BUILDER_CONFIG_NAMES_TO_TEST = ["tiny"]
  SPLITS = SPLITS
  SKIP_CHECKSUMS = True
  EXAMPLE_DIR = str(builder_lib.Builder.code_path.parent / "dummy_data")


if __name__ == "__main__":
  tfds_testing.test_main()
