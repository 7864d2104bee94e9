"""Where the tests find the checkout and their shared files, wherever a test file sits.

A test file under tests/<package>/... computes no path from its own place: it takes
these, so a test file can move between folders without a path changing.
"""

import os

TESTS = os.path.dirname(os.path.abspath(__file__))  # tests/
REPO = os.path.dirname(TESTS)  # The checkout: cttp_jax/, data_prep/, experiments/, docs/, ...
SCRIPTS = os.path.join(TESTS, "scripts")  # Helpers the tests run in their own processes.
TFDS_CASES = os.path.join(TESTS, "tfds_cases")  # tfds.testing cases, run in their own process.
