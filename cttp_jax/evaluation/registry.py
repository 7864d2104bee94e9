"""The evaluator registry: runs the evaluators named in a config's `evals`.

`config.evals` maps an evaluator name (a module of
cttp_jax/evaluation/evaluators/) to its settings, as big_vision's
`config.evals`:

    results = registry.run_evals(encoder, ds, config.evals, batch_size=128)

Each evaluator returns its part of the results (e.g. 'classification',
'alignment'); the parts are merged into one dict, the structure of
results.json. Features are embedded once per split that any of them reads.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Mapping

import ml_collections

from cttp_jax import timing
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation.evaluators import alignment
from cttp_jax.evaluation.evaluators import base
from cttp_jax.evaluation.evaluators import insertion
from cttp_jax.evaluation.evaluators import knn
from cttp_jax.evaluation.evaluators import linear_probe
from cttp_jax.evaluation.evaluators import paper_probe
from cttp_jax.evaluation.evaluators import partners
from cttp_jax.evaluation.evaluators import pose
from cttp_jax.evaluation.evaluators import retrieval
from cttp_jax.evaluation.evaluators import sensor_pairs
from cttp_jax.evaluation.evaluators import tsne

EVALUATORS = {"retrieval": retrieval, "knn": knn, "linear_probe": linear_probe, "pose": pose,
              "alignment": alignment, "insertion": insertion, "tsne": tsne, "partners": partners,
              "sensor_pairs": sensor_pairs, "paper_probe": paper_probe}


class EvalConfigError(ValueError):
  """config.evals names an unknown evaluator or gives one the wrong settings."""


def get_evaluator(name: str):
  if name not in EVALUATORS:
    raise EvalConfigError(f"config.evals: unknown evaluator {name!r}; known: "
                          f"{', '.join(sorted(EVALUATORS))}")
  return EVALUATORS[name]


def check(evals: Mapping[str, Any]) -> None:
  """Raises unless every entry names a known evaluator with exactly its settings."""
  for name, settings in evals.items():
    fields = get_evaluator(name).FIELDS
    if not hasattr(settings, "keys"):
      raise EvalConfigError(f"config.evals.{name}: expected a dict of settings, got {settings!r}")
    given = set(settings.keys())
    missing, unknown = set(fields) - given, given - set(fields)
    if missing or unknown:
      raise EvalConfigError(
          f"config.evals.{name}: missing {sorted(missing)}, unknown {sorted(unknown)}; "
          f"expected the fields {', '.join(fields)}")


def select(evals: ml_collections.ConfigDict, names: Iterable[str] | None = None,
           exclude: Iterable[str] = ()) -> ml_collections.ConfigDict:
  """The entries of `evals` named in `names` (default: all), less those in `exclude`."""
  names = list(evals.keys()) if names is None else list(names)
  for name in list(names) + list(exclude):
    get_evaluator(name)
  absent = [n for n in names if n not in evals]
  if absent:
    raise EvalConfigError(f"config.evals has no {', '.join(absent)}; it has "
                          f"{', '.join(evals.keys())}")
  return ml_collections.ConfigDict({n: evals[n] for n in names if n not in set(exclude)})


def required_splits(evals: Mapping[str, Any]) -> tuple[str, ...]:
  """The splits the evaluators read, each once, in the order they are named."""
  out: list[str] = []
  for name, settings in evals.items():
    out += [s for s in get_evaluator(name).splits(settings) if s not in out]
  return tuple(out)


def evaluate_features(features: Mapping[str, Mapping], evals: Mapping[str, Any],
                      context: base.Context = base.Context()) -> dict[str, Any]:
  """Every evaluator of `evals` on features {split: {sensor: feats}}; merged results.
  A figure several of them read (base.once) is computed once, for these features only."""
  check(evals)
  context = dataclasses.replace(context, shared={})
  results: dict[str, Any] = {}
  for name, settings in evals.items():
    with timing.phase(f"eval {name}"):
      found = get_evaluator(name).evaluate(features, settings, context)
    for key, value in found.items():
      if key in results and results[key] != value:
        raise EvalConfigError(f"config.evals.{name} writes results[{key!r}], which another "
                              "evaluator wrote differently")
      results[key] = value
  return results


def run_evals(encoder: features_lib.Encoder, ds: dataset_lib.PairedDataset,
              evals: ml_collections.ConfigDict, *, batch_size: int = 128,
              cache_dir: str | None = None, refresh: bool = False,
              max_examples: int | None = None, out_dir: str | None = None,
              name: str = "CTTP", split_map: Mapping[str, str] | None = None) -> dict[str, Any]:
  """Embeds the splits `evals` reads with `encoder`, then runs its evaluators.

  Features are cached in `cache_dir` (see features.py) or, without one, kept in
  memory; `max_examples` keeps each split's first rows only, a fixed subset
  cheap enough to evaluate during training (uncached; a split read in halves
  gets twice that). `out_dir` is where evaluators that draw write their files;
  `name` titles them. `split_map` ({read split: split read instead}) feeds an
  evaluator another split, or a half of one's grasps ("unseen_tools_val:a",
  features.grasp_half), under the name it reads: base.VALIDATION_SPLITS reads
  validation data only, for learning curves and for choosing settings.
  """
  check(evals)  # Before any embedding work.
  splits = required_splits(evals)
  if cache_dir is not None and max_examples is not None:
    raise ValueError("run_evals: max_examples subsets are never cached; pass no cache_dir")
  source = {s: (split_map or {}).get(s, s) for s in splits}
  real = list(dict.fromkeys(features_lib.parse_source(v)[0] for v in source.values()))
  halved = {features_lib.parse_source(v)[0] for v in source.values()
            if features_lib.parse_source(v)[1]}
  if cache_dir is not None:
    found = features_lib.all_features(encoder, ds, real, cache_dir, refresh=refresh,
                                      batch_size=batch_size)
  else:
    for split in real:  # Fail on a missing split before any embedding work.
      ds.num_examples(split)
    found = {r: features_lib.compute_features(
        encoder, ds, r, batch_size,
        max_examples and (2 * max_examples if r in halved else max_examples)) for r in real}
  feats = {s: features_lib.view(found, source[s]) for s in splits}
  context = base.Context(name=name, out_dir=out_dir, tool_names=ds.tool_names,
                         dataset_metadata=ds.metadata)
  return evaluate_features(feats, evals, context)


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  """Flat figures of one method's results (those of every evaluator that ran)."""
  out: dict[str, float] = {}
  for evaluator in EVALUATORS.values():
    if hasattr(evaluator, "summarise") and evaluator.RESULT_KEY in results:
      out.update(evaluator.summarise(results))
  return out
