"""ImageNet ResNet-50 weights (Keras, torchvision) -> our flax ResNet-50.

  params, batch_stats = keras_resnet50_to_flax('resnet50_..._notop.h5')   # v1
  params, batch_stats = torchvision_resnet50_to_flax(state_dict)          # v1.5
  convert('keras', in_path, out_dir)      # what `cttp-convert-weights` runs (cli/)
  params, batch_stats, meta = load_converted(out_dir)
  model = make_resnet(meta['architecture'], **meta['model_kwargs'])
  h = model.apply({'params': params, 'batch_stats': batch_stats},
                  normalise_input(x, meta['input_normalisation']), train=False)

Both converters check the result against our model's own variable tree: every
source weight is mapped (the classifier is dropped) and every flax variable is
filled with the right shape, or a ConversionError lists what is wrong.

Keras' ResNet50 differs from ours only in ways that convert exactly:
  * its convs have biases; each feeds a BatchNorm, so the bias folds into the
    moving mean (mean' = mean - b);
  * its BatchNorm epsilon is 1.001e-5 (recorded in `model_kwargs`);
  * it zero-pads the stem max-pool where we pad with -inf. The pool follows a
    ReLU and every window holds a real pixel, so the maxima are equal;
  * it takes BGR input. We flip the stem kernel's input channels so that both
    converted models take RGB (`bgr_to_rgb=False` keeps Keras' order).
Its ZeroPadding2D(3) + 'valid' 7x7/2 stem and 'same' 3x3/1 convs are our
symmetric paddings already.

(Over 400 lines: two sources' name maps, their checks and the saved format are
one job, read together when a source's layout changes.)
"""

import functools
import os
import re
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import traverse_util

from cttp_jax.models.resnet import make_resnet

ARCHITECTURE = 'resnet50'
SOURCES = ('keras', 'torchvision')
KERAS_BN_EPSILON = 1.001e-5

# make_resnet kwargs that reproduce each source's function.
MODEL_KWARGS = {
    'keras': {'variant': 'v1', 'norm_epsilon': KERAS_BN_EPSILON},
    'torchvision': {'variant': 'v1.5', 'norm_epsilon': 1e-5},
}

# Model input = (x[..., order] * scale - mean) / std, for x RGB in [0, 1]; mean
# and std are in the model's channel order. Keras' is its 'caffe' mode (BGR,
# 0..255, ImageNet mean subtracted, no std); torchvision's the usual mean/std.
_CAFFE_MEAN_BGR = (103.939, 116.779, 123.68)
INPUT_NORMALISATION = {
    'keras': {'channel_order': 'RGB', 'scale': 255.0,
              'mean': list(_CAFFE_MEAN_BGR[::-1]), 'std': [1.0, 1.0, 1.0]},
    'keras_bgr': {'channel_order': 'BGR', 'scale': 255.0,
                  'mean': list(_CAFFE_MEAN_BGR), 'std': [1.0, 1.0, 1.0]},
    'torchvision': {'channel_order': 'RGB', 'scale': 1.0,
                    'mean': [0.485, 0.456, 0.406], 'std': [0.229, 0.224, 0.225]},
}
_NORM_DOC = ('model input = (x[..., channels] * scale - mean) / std, where x is '
             'RGB in [0, 1], channels reorders RGB to channel_order, and mean/std '
             'are given in channel_order')


class ConversionError(ValueError):
  """A weights file or state dict that does not map onto our ResNet-50."""


def normalise_input(x, norm: Mapping[str, Any]):
  """RGB images in [0, 1] (..., H, W, 3) -> the input a converted model expects."""
  if norm['channel_order'] == 'BGR':
    x = x[..., ::-1]
  mean = jnp.asarray(norm['mean'], jnp.float32)
  std = jnp.asarray(norm['std'], jnp.float32)
  return (jnp.asarray(x, jnp.float32) * norm['scale'] - mean) / std


@functools.cache
def expected_shapes(architecture: str = ARCHITECTURE, arch_kwargs: tuple = ()
                    ) -> dict[tuple[str, ...], tuple[int, ...]]:
  """Our ResNet's variables, flattened: ('params'|'batch_stats', ...) -> shape.
  arch_kwargs: make_resnet's shape-setting kwargs (width, stage_sizes,
  small_input_stem) as sorted (key, value) pairs. Shapes do not depend on
  variant or input size, so one trace serves both."""
  model = make_resnet(architecture, **dict(arch_kwargs))
  variables = jax.eval_shape(lambda: model.init(
      jax.random.key(0, impl='rbg'), jnp.zeros((1, 64, 64, 3)), train=False))
  return {k: tuple(v.shape) for k, v in traverse_util.flatten_dict(variables).items()}


def _to_variables(flat: Mapping[tuple[str, ...], np.ndarray], unmapped: list[str],
                  where: str, source_name: Callable[[tuple[str, ...]], str],
                  architecture: str = ARCHITECTURE, arch_kwargs: tuple = ()
                  ) -> tuple[dict, dict]:
  """Checks a flat {path: array} against our tree and nests it. source_name
  names the source weight behind a flax path, for the error message."""
  expected = expected_shapes(architecture, arch_kwargs)

  def both(k):
    return f"{source_name(k)} (-> {'/'.join(k)})"
  missing = sorted(both(k) for k in expected.keys() - flat.keys())
  # A path outside our tree (e.g. a layer5) is a source weight we cannot place.
  unmapped = sorted([*unmapped, *(both(k) for k in flat.keys() - expected.keys())])
  wrong = sorted(f'{both(k)}: got {tuple(v.shape)}, expected {expected[k]}'
                 for k, v in flat.items() if k in expected and tuple(v.shape) != expected[k])
  problems = [f'{label} ({len(items)}): {", ".join(items)}' for label, items in (
      ('unmapped source weights', unmapped), ('missing source weights', missing),
      ('shape mismatches', wrong)) if items]
  if problems:
    raise ConversionError(f'{where} does not map onto {_arch_title(architecture, arch_kwargs)}:'
                          '\n  ' + '\n  '.join(problems))
  tree = traverse_util.unflatten_dict({k: np.asarray(v, np.float32) for k, v in flat.items()})
  return tree['params'], tree['batch_stats']


def _arch_title(architecture: str, arch_kwargs: tuple) -> str:
  title = architecture.replace('resnet', 'ResNet-')
  return f'{title} ({", ".join(f"{k}={v}" for k, v in arch_kwargs)})' if arch_kwargs else title


# ---- torchvision (v1.5) ----

_TORCH_BLOCK = re.compile(r'layer(\d+)\.(\d+)\.(conv\d|bn\d|downsample\.[01])')
_TORCH_LEAF = {  # torch leaf -> (collection, flax leaf)
    'weight': None,  # kernel or scale, decided by the module type
    'bias': ('params', 'bias'),
    'running_mean': ('batch_stats', 'mean'),
    'running_var': ('batch_stats', 'var'),
}
_TORCH_DROPPED = ('fc.weight', 'fc.bias')  # the ImageNet classifier
_TORCH_NAME = {'kernel': 'weight', 'scale': 'weight', 'bias': 'bias',
               'mean': 'running_mean', 'var': 'running_var'}


def _torch_module(prefix: str) -> tuple[str, ...] | None:
  """torchvision module path -> our module path (stage i = layer i, block j+1)."""
  if prefix in ('conv1', 'bn1'):
    return ('stem_conv',) if prefix == 'conv1' else ('stem_norm',)
  m = _TORCH_BLOCK.fullmatch(prefix)
  if not m:
    return None
  layer = {'downsample.0': 'proj_conv', 'downsample.1': 'proj_norm'}.get(m[3])
  return (f'stage{m[1]}_block{int(m[2]) + 1}', layer or m[3].replace('bn', 'norm'))


def torchvision_name(path: tuple[str, ...]) -> str:
  """Inverse of _torch_module: our variable ('params'|'batch_stats', *module,
  leaf) -> its torchvision state-dict key (error messages, the export)."""
  _, *module, leaf = path
  if len(module) == 1:
    prefix = 'conv1' if module[0] == 'stem_conv' else 'bn1'
  else:
    i, j = re.fullmatch(r'stage(\d+)_block(\d+)', module[0]).groups()
    sub = {'proj_conv': 'downsample.0', 'proj_norm': 'downsample.1'}.get(module[1])
    prefix = f"layer{i}.{int(j) - 1}.{sub or module[1].replace('norm', 'bn')}"
  return f'{prefix}.{_TORCH_NAME[leaf]}'


def torchvision_resnet50_to_flax(state_dict: Mapping[str, Any], *,
                                 where: str = 'state dict') -> tuple[dict, dict]:
  """torchvision `resnet50().state_dict()` (numpy or torch values) -> (params,
  batch_stats) for make_resnet('resnet50', variant='v1.5')."""
  return torchvision_resnet_to_flax(state_dict, where=where)


def torchvision_resnet_to_flax(state_dict: Mapping[str, Any], architecture: str = ARCHITECTURE,
                               *, where: str = 'state dict', **arch_kwargs
                               ) -> tuple[dict, dict]:
  """A torchvision-layout ResNet state dict (numpy or torch values) -> (params,
  batch_stats) for make_resnet(architecture, **arch_kwargs); arch_kwargs set
  the shapes (width, stage_sizes, small_input_stem) where they are not
  torchvision's own, as in an export of a small run (cttp_jax/models/export.py)."""
  flat, unmapped = {}, []
  for key, value in state_dict.items():
    if key in _TORCH_DROPPED:
      continue
    prefix, _, leaf = key.rpartition('.')
    module = _torch_module(prefix)
    if module is None or (leaf not in _TORCH_LEAF and leaf != 'num_batches_tracked'):
      unmapped.append(key)
      continue
    if leaf == 'num_batches_tracked':  # flax BN keeps no step count
      continue
    value = np.asarray(value.detach().cpu().numpy() if hasattr(value, 'detach') else value)
    is_conv = 'conv' in module[-1]
    if leaf == 'weight':
      # torch conv OIHW -> flax HWIO; a 4-d check keeps a bad shape reportable.
      collection, name = ('params', 'kernel') if is_conv else ('params', 'scale')
      if is_conv and value.ndim == 4:
        value = value.transpose(2, 3, 1, 0)
    else:
      collection, name = _TORCH_LEAF[leaf]
      if is_conv:  # our convs have no bias
        unmapped.append(key)
        continue
    flat[(collection, *module, name)] = value
  return _to_variables(flat, unmapped, where, torchvision_name, architecture,
                       tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                                    for k, v in arch_kwargs.items())))


def flax_to_torchvision(params: Mapping[str, Any], batch_stats: Mapping[str, Any],
                        num_batches_tracked: int = 0) -> dict[str, np.ndarray]:
  """The inverse of torchvision_resnet_to_flax: our ResNet's (params,
  batch_stats) -> a torchvision state dict without `fc` (HWIO -> OIHW).
  torchvision's BatchNorm also keeps `num_batches_tracked`, which
  load_state_dict(strict=True) requires; eval mode never reads it."""
  flat = traverse_util.flatten_dict({'params': params, 'batch_stats': batch_stats})
  out = {}
  for path, value in flat.items():
    value = np.asarray(value, np.float32)
    out[torchvision_name(path)] = np.ascontiguousarray(
        value.transpose(3, 2, 0, 1) if value.ndim == 4 else value)
    if path[-1] == 'mean':
      out[torchvision_name(path).replace('running_mean', 'num_batches_tracked')] = np.asarray(
          num_batches_tracked, np.int64)
  return out


def load_torch_state_dict(path: str) -> dict[str, np.ndarray]:
  """A .pth file written by torch.save(model.state_dict()) -> numpy arrays."""
  try:
    import torch  # pylint: disable=g-import-not-at-top
  except ImportError as e:
    raise ConversionError(
        f'Reading {path} needs torch (pip install torch); or pass a dict of '
        'numpy arrays to torchvision_resnet50_to_flax.') from e
  try:
    obj = torch.load(path, map_location='cpu', weights_only=True)
  except Exception as e:  # torch raises several types for non-torch files
    raise ConversionError(f'{path} is not a torch state dict file: {e}') from e
  # Training checkpoints often wrap the state dict.
  if isinstance(obj, Mapping) and 'conv1.weight' not in obj:
    for wrapper in ('state_dict', 'model'):
      if isinstance(obj.get(wrapper), Mapping):
        obj = obj[wrapper]
        break
  if not isinstance(obj, Mapping) or not all(torch.is_tensor(v) for v in obj.values()):
    raise ConversionError(f'{path} holds {type(obj).__name__}, not a state dict of tensors.')
  return {k: v.detach().cpu().numpy() for k, v in obj.items()}


# ---- Keras (v1) ----

_KERAS_BLOCK = re.compile(r'conv(\d)_block(\d+)_(\d)_(conv|bn)')
_KERAS_DROPPED = ('predictions',)  # the ImageNet classifier (include_top=True)
_KERAS_NAME = {'kernel': 'kernel', 'scale': 'gamma', 'bias': 'beta',
               'mean': 'moving_mean', 'var': 'moving_variance'}


def _keras_module(name: str) -> tuple[str, ...] | None:
  """Keras layer name -> our module path (convK_blockJ -> stageK-1_blockJ;
  sub-layer 0 is the projection shortcut)."""
  if name in ('conv1_conv', 'conv1_bn'):
    return ('stem_conv',) if name == 'conv1_conv' else ('stem_norm',)
  m = _KERAS_BLOCK.fullmatch(name)
  if not m:
    return None
  kind = 'conv' if m[4] == 'conv' else 'norm'
  layer = f'proj_{kind}' if m[3] == '0' else f'{kind}{m[3]}'
  return (f'stage{int(m[1]) - 1}_block{m[2]}', layer)


def _keras_name(path: tuple[str, ...]) -> str:
  """Inverse of _keras_module, for error messages."""
  _, *module, leaf = path
  kind = 'conv' if 'conv' in module[-1] else 'bn'
  if len(module) == 1:
    layer = f'conv1_{kind}'
  else:
    i, j = re.fullmatch(r'stage(\d+)_block(\d+)', module[0]).groups()
    k = '0' if module[1].startswith('proj') else module[1][-1]
    layer = f'conv{int(i) + 1}_block{j}_{k}_{kind}'
  return f'{layer}/{_KERAS_NAME[leaf]}'


def _leaf_layers(model):
  """Layers with nested models flattened (a ResNet50 inside a wrapper model)."""
  for layer in model.layers:
    if hasattr(layer, 'layers'):
      yield from _leaf_layers(layer)
    else:
      yield layer


def _keras_weights(model) -> tuple[dict[str, dict[str, np.ndarray]], list[str]]:
  """Layer name -> {weight name: array} for every layer that has weights."""
  import keras  # pylint: disable=g-import-not-at-top
  def arr(v):
    return None if v is None else np.asarray(keras.ops.convert_to_numpy(v), np.float32)
  layers, unmapped = {}, []
  for layer in _leaf_layers(model):
    if not layer.weights or layer.name in _KERAS_DROPPED:
      continue
    if isinstance(layer, keras.layers.Conv2D):
      layers[layer.name] = {'kernel': arr(layer.kernel),
                            'bias': arr(layer.bias) if layer.use_bias else None}
    elif isinstance(layer, keras.layers.BatchNormalization):
      if not np.isclose(layer.epsilon, KERAS_BN_EPSILON, rtol=1e-9, atol=0):
        raise ConversionError(f'Keras layer {layer.name} has BatchNorm epsilon '
                              f'{layer.epsilon}; ResNet50 uses {KERAS_BN_EPSILON}.')
      layers[layer.name] = {'gamma': arr(getattr(layer, 'gamma', None)),
                            'beta': arr(getattr(layer, 'beta', None)),
                            'mean': arr(layer.moving_mean), 'var': arr(layer.moving_variance)}
    else:
      unmapped.append(layer.name)
  return layers, unmapped


def keras_resnet50_to_flax(keras_model_or_path, *, bgr_to_rgb: bool = True,
                           where: str | None = None) -> tuple[dict, dict]:
  """keras.applications.ResNet50 (model or weights file) -> (params,
  batch_stats) for make_resnet('resnet50', variant='v1', norm_epsilon=1.001e-5).

  With bgr_to_rgb the converted model takes RGB input (INPUT_NORMALISATION
  ['keras']); without, Keras' own BGR order (['keras_bgr']).
  """
  model = keras_model_or_path
  if isinstance(model, (str, os.PathLike)):
    where = where or str(model)
    model = load_keras_model(model)
  where = where or f'Keras model {model.name!r}'
  layers, unmapped = _keras_weights(model)
  flat = {}
  for name, weights in layers.items():
    module = _keras_module(name)
    if module is None:
      unmapped.append(name)
    elif 'kernel' in weights:
      kernel = weights['kernel']  # Keras kernels are HWIO already
      if bgr_to_rgb and module == ('stem_conv',):
        kernel = kernel[:, :, ::-1, :]
      flat[('params', *module, 'kernel')] = kernel
    else:
      conv = layers.get(name[:-len('bn')] + 'conv', {})
      # A conv bias only shifts the BN input: fold it into the moving mean.
      bias = conv.get('bias')
      mean = weights['mean'] if bias is None else weights['mean'] - bias
      gamma, beta = weights['gamma'], weights['beta']  # None if scale/center=False
      flat[('params', *module, 'scale')] = np.ones_like(mean) if gamma is None else gamma
      flat[('params', *module, 'bias')] = np.zeros_like(mean) if beta is None else beta
      flat[('batch_stats', *module, 'mean')] = mean
      flat[('batch_stats', *module, 'var')] = weights['var']
  # A conv bias without a BN after it would have nowhere to go.
  for name, weights in layers.items():
    if weights.get('bias') is not None and name[:-len('conv')] + 'bn' not in layers:
      unmapped.append(f'{name}/bias')
  return _to_variables(flat, unmapped, where, _keras_name)


def load_keras_model(path: str):
  """A ResNet50 from a full-model file (.keras, Keras-saved .h5) or a weights
  file (.h5 as keras.applications downloads it, or .weights.h5), with or
  without the classifier."""
  import keras  # pylint: disable=g-import-not-at-top
  path = os.fspath(path)
  if not path.endswith(('.h5', '.hdf5', '.keras')):
    raise ConversionError(f'{path}: expected a Keras .h5, .hdf5 or .keras file.')
  try:
    if path.endswith('.keras') or _is_full_h5_model(path):
      return keras.models.load_model(path, compile=False)
  except Exception as e:
    raise ConversionError(f'{path}: Keras could not load the model: {e}') from e
  errors = []
  for include_top in (False, True):  # the notop file is the common one
    try:
      return keras.applications.ResNet50(weights=path, include_top=include_top)
    except Exception as e:  # Keras raises ValueError on layer/shape mismatch
      errors.append(f'include_top={include_top}: {e}')
  raise ConversionError(f'{path} does not hold Keras ResNet50 weights:\n  ' + '\n  '.join(errors))


def _is_full_h5_model(path: str) -> bool:
  import h5py  # pylint: disable=g-import-not-at-top
  try:
    with h5py.File(path, 'r') as f:
      return 'model_config' in f.attrs
  except OSError as e:
    raise ConversionError(f'{path} is not an HDF5 file: {e}') from e


# ---- checkpoints ----

def metadata_for(source: str, source_file: str = '', *, bgr_to_rgb: bool = True) -> dict:
  """What a baseline needs to rebuild and feed the converted model."""
  if source not in SOURCES:
    raise ConversionError(f'Unknown source {source!r}; expected one of {SOURCES}.')
  norm_key = 'keras_bgr' if source == 'keras' and not bgr_to_rgb else source
  return {
      'format_version': 1,
      'source': source,
      'source_file': os.path.basename(source_file),
      'architecture': ARCHITECTURE,
      'model_kwargs': dict(MODEL_KWARGS[source]),
      'input_normalisation': {**INPUT_NORMALISATION[norm_key], 'formula': _NORM_DOC},
  }


def save_converted(out_dir: str, params, batch_stats, metadata: Mapping[str, Any], *,
                   overwrite: bool = False) -> None:
  """Writes one orbax checkpoint: item 'state' ({params, batch_stats}) and item
  'metadata' (JSON). Orbax writes to a temporary dir and renames it on commit."""
  import orbax.checkpoint as ocp  # pylint: disable=g-import-not-at-top
  with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as ckptr:
    ckptr.save(os.path.abspath(out_dir), args=ocp.args.Composite(
        state=ocp.args.StandardSave({'params': params, 'batch_stats': batch_stats}),
        metadata=ocp.args.JsonSave(dict(metadata))), force=overwrite)


def load_converted(path: str) -> tuple[dict, dict, dict]:
  """(params, batch_stats, metadata) as written by save_converted."""
  import orbax.checkpoint as ocp  # pylint: disable=g-import-not-at-top
  if not os.path.isdir(path):
    raise FileNotFoundError(f'No converted checkpoint at {path}.')
  with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as ckptr:
    restored = ckptr.restore(os.path.abspath(path), args=ocp.args.Composite(
        state=ocp.args.StandardRestore(), metadata=ocp.args.JsonRestore()))
  state = restored['state']
  return state['params'], state['batch_stats'], dict(restored['metadata'])


def convert(source: str, in_path: str, out_dir: str, *, bgr_to_rgb: bool = True,
            overwrite: bool = False) -> dict:
  """File -> orbax checkpoint at out_dir; returns the metadata written."""
  metadata = metadata_for(source, in_path, bgr_to_rgb=bgr_to_rgb)
  if not os.path.isfile(in_path):
    raise FileNotFoundError(f'No such weights file: {in_path}')
  if os.path.exists(out_dir) and not overwrite:
    raise FileExistsError(f'{out_dir} exists; pass --overwrite to replace it.')
  if source == 'keras':
    params, batch_stats = keras_resnet50_to_flax(in_path, bgr_to_rgb=bgr_to_rgb)
  else:
    params, batch_stats = torchvision_resnet50_to_flax(
        load_torch_state_dict(in_path), where=in_path)
  save_converted(out_dir, params, batch_stats, metadata, overwrite=overwrite)
  return metadata
