"""Offline proxy for the paper's robot peg-insertion experiment.

The robot trial (paper §IV-D) classifies an unseen tool from a GelSlim touch,
then estimates its in-hand pose to reorient and insert it, with heads trained
on Soft Bubble features only. Offline we cannot insert anything, so a trial
counts as a success when the predicted class is right AND the pose error is
inside tolerances a peg could absorb. Defaults: |theta| < 5 deg, |y|, |z|
< 2 mm (our choice; the paper states no tolerance). The result is NOT the
robot's success rate and is labelled as such in its 'note'.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from cttp_jax.evaluation import probes
from data_prep import sensors as sensors_lib


def note(sensors: tuple[str, str] = sensors_lib.TOUCH2TOUCH) -> str:
  """The result's label: what the proxy is, for heads trained on sensors[0], run on sensors[1]."""
  trained, run_on = (sensors_lib.get(s).short_title for s in sensors)
  return (f'offline proxy for the robot insertion trials: heads trained on {trained} features '
          f'of unseen_tools_val, run on {run_on} features of unseen_tools_test; a trial succeeds '
          'when the tool class is right and the pose error is within the tolerances. Not a '
          'robot success rate.')


def insertion_success(pred_class, true_class, pose_err, *, theta_tol_deg: float = 5.0,
                      yz_tol_mm: float = 2.0) -> np.ndarray:
  """Bool per example: right class, |y|,|z| err < yz_tol_mm, |theta| err < theta_tol_deg.

  pose_err is [N, 3] signed error (y_mm, z_mm, theta_deg); strict inequalities.
  """
  err = np.abs(np.asarray(pose_err, np.float64))
  pose_ok = (err[:, 0] < yz_tol_mm) & (err[:, 1] < yz_tol_mm) & (err[:, 2] < theta_tol_deg)
  return (np.asarray(pred_class) == np.asarray(true_class)) & pose_ok


def stratified_trials(tool, num_trials: int = 30, seed: int = 0) -> np.ndarray:
  """Sorted row indices of `num_trials` trials, as evenly spread over tools as
  the data allow (10 per tool for 3 tools; a short tool's quota goes to the others)."""
  tool = np.asarray(tool)
  num_trials = min(num_trials, len(tool))
  rng = np.random.default_rng(seed)
  pools = {t: list(rng.permutation(np.flatnonzero(tool == t))) for t in np.unique(tool)}
  chosen = []
  while len(chosen) < num_trials:  # Round robin over tools, so quotas differ by <= 1.
    for t in pools:
      if pools[t] and len(chosen) < num_trials:
        chosen.append(pools[t].pop())
  return np.sort(np.asarray(chosen, np.int64))


def insertion_proxy(train: Mapping, test: Mapping, key: str = 'h', *,
                    num_trials: int = 30, theta_tol_deg: float = 5.0, yz_tol_mm: float = 2.0,
                    seed: int = 0, probe_kw: Mapping | None = None,
                    pose_kw: Mapping | None = None,
                    sensors: tuple[str, str] = sensors_lib.TOUCH2TOUCH) -> dict[str, Any]:
  """Class head + per-finger pose heads fitted on one sensor's features (`train`, normally
  the Bubble's of unseen_tools_val), scored on another's (`test`, normally the GelSlim's
  of unseen_tools_test); `sensors` names the two in the result's note.

  Returns successes out of `num_trials` stratified trials (the paper's 30), the
  same on every test example, and the class / pose parts separately.
  """
  probe_kw = {'seed': seed, **(probe_kw or {})}
  pose_kw = {'seed': seed, **(pose_kw or {})}
  train_idx, test_idx, classes = probes.remap_labels(train['tool'], test['tool'])
  params, predict = probes.fit_linear_probe(train[key], train_idx, len(classes), **probe_kw)
  pred_class = np.asarray(predict(params, test[key])).argmax(-1)
  heads = probes.fit_pose_per_finger(train, key, **pose_kw)
  pose_err = probes.predict_pose_per_finger(heads, test, key) - np.asarray(test['pose'])

  success = insertion_success(pred_class, test_idx, pose_err, theta_tol_deg=theta_tol_deg,
                              yz_tol_mm=yz_tol_mm)
  class_ok = pred_class == test_idx
  pose_ok = insertion_success(test_idx, test_idx, pose_err, theta_tol_deg=theta_tol_deg,
                              yz_tol_mm=yz_tol_mm)
  trials = stratified_trials(test['tool'], num_trials, seed)
  return {
      'note': note(sensors),
      'successes': int(success[trials].sum()),
      'num_trials': int(len(trials)),
      'class_correct_trials': int(class_ok[trials].sum()),
      'trial_indices': trials.tolist(),
      'trial_tools': np.asarray(test['tool'])[trials].tolist(),
      'success_rate_trials': float(success[trials].mean()),
      'success_rate_all': float(success.mean()),
      'class_accuracy_all': float(class_ok.mean()),
      'pose_ok_rate_all': float(pose_ok.mean()),
      'num_test': int(len(success)),
      'tolerances': {'theta_deg': float(theta_tol_deg), 'y_mm': float(yz_tol_mm),
                     'z_mm': float(yz_tol_mm)},
      'classes': classes.tolist(),
  }
