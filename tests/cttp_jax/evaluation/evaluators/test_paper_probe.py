"""The paper's probe protocol (evaluators/paper_probe.py) against independent references:
the authors' row order rebuilt with torch's own random_split / ConcatDataset as their
datasets.py calls them, and the probe's training against torch's Linear, Adam,
CrossEntropyLoss and DataLoader(shuffle=False, drop_last=True)."""

from __future__ import annotations

import numpy as np
import pytest

from cttp_jax.evaluation.evaluators import paper_probe

torch = pytest.importorskip("torch")

SEEN = ["s0", "s1", "s2", "s3"]
UNSEEN = ["u0", "u1"]
GRASPS = 21  # Per tool; a multiple of 3 as the real data's 1,344.


def _authors_split_rows(tools, grasps, train: bool):
  """The authors' get_tactile_datasets on index lists: per finger, every 3rd file from
  offsets 0, 1, 2 of the concatenated tools, random_split with manual_seed(0), then
  ConcatDataset(right subsets + left subsets). Returns {split: [(tool, finger, grasp)]}."""
  from torch.utils.data import ConcatDataset, random_split  # pylint: disable=g-import-not-at-top
  files = [(t, g) for t in tools for g in range(grasps)]
  out = {}
  for finger in (0, 1):
    for offset in range(3):
      subset = [(t, finger, g) for t, g in files[offset::3]]
      gen = lambda: torch.Generator().manual_seed(0)
      if train:
        n_train = int(0.8 * len(subset))
        tr, held = random_split(subset, [n_train, len(subset) - n_train], generator=gen())
        n_val = int(0.5 * len(held))
        val, test = random_split(held, [n_val, len(held) - n_val], generator=gen())
        parts = {"train": tr, "unseen_grasps_val": val, "unseen_grasps_test": test}
      else:
        n_val = int(0.5 * len(subset))
        val, test = random_split(subset, [n_val, len(subset) - n_val], generator=gen())
        parts = {"unseen_tools_val": val, "unseen_tools_test": test}
      for split, part in parts.items():
        out.setdefault(split, []).append(part)
  return {split: list(ConcatDataset(parts)) for split, parts in out.items()}


def test_rows_are_in_the_authors_concat_order():
  metadata = {"seen_tools": SEEN, "unseen_tools": UNSEEN, "num_grasps_per_tool": GRASPS,
              "split_seed": 0, "split_permutation": "torch"}
  names = SEEN + UNSEEN
  rows = paper_probe.authors_rows(metadata, names)
  want = {**_authors_split_rows(SEEN, GRASPS, True), **_authors_split_rows(UNSEEN, GRASPS, False)}
  for split, items in want.items():
    assert rows[split] == [(names.index(t), f, g) for t, f, g in items], split


def test_the_in_order_probe_matches_torch_step_for_step():
  """Same init, data and batches: the weights after training agree with torch's to float
  precision, and the per-batch mean accuracy on a test set is torch's."""
  rng = np.random.default_rng(0)
  d, c, n, bs = 12, 4, 70, 16  # 70 rows: 4 whole batches, 6 rows dropped.
  x = rng.normal(size=(n, d)).astype(np.float32)
  y = rng.integers(c, size=n)
  x[np.arange(n), y] += 2.0  # Learnable.
  init = paper_probe.torch_linear_init(d, c, np.random.default_rng(1))
  got = paper_probe.fit_in_order(x, y, c, learning_rate=3e-2, epochs=5, batch_size=bs, params=init)

  linear = torch.nn.Linear(d, c)
  with torch.no_grad():
    linear.weight.copy_(torch.tensor(np.asarray(init["kernel"]).T))
    linear.bias.copy_(torch.tensor(np.asarray(init["bias"])))
  opt = torch.optim.Adam(linear.parameters(), lr=3e-2)
  loader = torch.utils.data.DataLoader(
      torch.utils.data.TensorDataset(torch.tensor(x), torch.tensor(y)), batch_size=bs,
      shuffle=False, drop_last=True)
  for _ in range(5):
    for xb, yb in loader:
      opt.zero_grad()
      torch.nn.CrossEntropyLoss()(linear(xb), yb).backward()
      opt.step()
  np.testing.assert_allclose(np.asarray(got["kernel"]), linear.weight.detach().numpy().T,
                             rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(np.asarray(got["bias"]), linear.bias.detach().numpy(), rtol=1e-4,
                             atol=1e-5)
  xt = rng.normal(size=(50, d)).astype(np.float32)
  yt = rng.integers(c, size=50)
  accuracy, correct = paper_probe.batch_mean_accuracy(got, xt, yt, bs)
  with torch.no_grad():
    per_batch = [(linear(torch.tensor(xt[i:i + bs])).argmax(1).numpy() == yt[i:i + bs]).mean()
                 for i in range(0, 48, bs)]
  assert accuracy == pytest.approx(float(np.mean(per_batch))) and len(correct) == 48
  assert paper_probe.batch_mean_accuracy(got, xt[:10], yt[:10], bs)[0] is None


def test_torch_init_is_uniform_in_one_over_root_fan_in():
  p = paper_probe.torch_linear_init(400, 9, np.random.default_rng(0))
  bound = 1 / np.sqrt(400)
  for v in (np.asarray(p["kernel"]), np.asarray(p["bias"])):
    assert v.min() >= -bound and v.max() <= bound and np.all(v != 0)
  assert np.asarray(p["kernel"]).std() == pytest.approx(bound / np.sqrt(3), rel=0.05)
