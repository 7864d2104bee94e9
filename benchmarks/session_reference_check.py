r"""Does a raw-pixel GelSlim probe read the tool from its session's reference?

  python benchmarks/session_reference_check.py DATA_DIR     # e.g. the `large` build

Each tool is recorded in its own session with one unpressed reference per
finger (as on the real rig), so a difference image carries that reference's
fixed noise: a linear probe on pixels could name the tool from it instead of
from the contact. This trains the probe of docs/scaling.md's raw-pixel row
(32 px, lr 3e-3, 100 epochs) on differences with each frame's own reference,
then with another tool's reference of the same finger; if the session were
what the probe reads, the second would collapse. Prints both G->G accuracies
on unseen grasps.
"""
import sys
import numpy as np

from cttp_jax.data import dataset, pipeline, preprocess, stats
from cttp_jax.evaluation import probes
ds = dataset.open_dataset(sys.argv[1])
norm = preprocess.Normalisation.from_stats(stats.load_or_compute_stats(ds))
def load(split, ref_mode):
  src = ds.source(split); X, y, refs = [], [], {}
  for i in range(len(src)):
    e = src[i]
    refs.setdefault((int(e['finger'])), {}).setdefault(int(e['tool']), e['gelslim_ref'])
  for i in range(len(src)):
    e = src[i]; f = int(e['finger'])
    if ref_mode == 'own': ref = e['gelslim_ref']
    else:  # Another tool's session reference (same finger): the next tool in the same split.
      tools = sorted(refs[f]); t = int(e['tool']); ref = refs[f][tools[(tools.index(t) + 1) % len(tools)]]
    X.append(preprocess.preprocess_gelslim(e['gelslim'], ref, 32, norm).reshape(-1)); y.append(int(e['tool']))
  return np.stack(X), np.array(y)
for mode in ['own', 'other']:
  Xtr, ytr = load('train', mode); Xte, yte = load('unseen_grasps_test', mode)
  tr_idx, te_idx, classes = probes.remap_labels(ytr, yte)
  params, predict = probes.fit_linear_probe(Xtr, tr_idx, len(classes), learning_rate=3e-3, epochs=100)
  pred = np.asarray(predict(params, Xte)).argmax(-1)
  print(mode, 'G->G raw pixels', round(100 * float((pred == te_idx).mean()), 1), flush=True)
