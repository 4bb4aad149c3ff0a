"""The weights file of MLP-MeanVar: a plain .npz (no pickle, readable without torch).

Keys: ``meta`` (a JSON string: format, version, feature names, layer sizes, output scale, the
training command and its summary) and the layer arrays ``w0, b0, w1, b1, w2, b2`` (float32,
``w`` of shape (out, in) as in torch.nn.Linear). Loading checks everything and raises
:class:`WeightsFileError` (a ValueError) naming the file and what is wrong.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import WeightsFileError
from .features import FEATURE_NAMES

__all__ = ["FORMAT", "FORMAT_VERSION", "MeanVarWeights", "load_weights", "save_weights",
           "default_weights_path"]

FORMAT = "d2oc-mlp-meanvar"
FORMAT_VERSION = 1
_LAYERS = ("w0", "b0", "w1", "b1", "w2", "b2")


def default_weights_path() -> Path:
    """The shipped weights for the sample map (trained by ``python -m experiments.train_meanvar``)."""
    return Path(__file__).resolve().parent / "meanvar_v1.npz"


def default_kernel_weights_path() -> Path:
    """The shipped weights for the kernel drive's points (``python -m experiments.train_meanvar
    --view kernel``; the file records the exact command)."""
    return Path(__file__).resolve().parent / "meanvar_kernel_v1.npz"


@dataclass(frozen=True)
class MeanVarWeights:
    """Parameters of the 2×64 ReLU MLP-MeanVar and what they were trained with."""

    layers: dict
    """{"w0": (64, F), "b0": (64,), "w1": (64, 64), "b1": (64,), "w2": (2, 64), "b2": (2,)}."""
    out_scale: float = 10.0
    """μ = out_scale · o0, σ² = out_scale² · exp(o1) (relative units)."""
    meta: dict = field(default_factory=dict)
    """Training command, data summary, held-out metrics."""


def save_weights(path: str | os.PathLike, w: MeanVarWeights) -> None:
    meta = dict(w.meta)
    meta.update(format=FORMAT, version=FORMAT_VERSION, feature_names=list(FEATURE_NAMES),
                out_scale=float(w.out_scale),
                shapes={k: list(np.shape(w.layers[k])) for k in _LAYERS})
    arrays = {k: np.asarray(w.layers[k], np.float32) for k in _LAYERS}
    with open(Path(path), "wb") as f:
        np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)


def load_weights(path: str | os.PathLike) -> MeanVarWeights:
    p = Path(path)
    if not p.is_file():
        raise WeightsFileError(f"{p}: MLP-MeanVar weights file not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            files = set(z.files)
            missing = ({"meta"} | set(_LAYERS)) - files
            if missing:
                raise WeightsFileError(f"{p}: missing key(s) {sorted(missing)} (has {sorted(files)})")
            meta_s = str(z["meta"][()])
            layers = {k: np.array(z[k]) for k in _LAYERS}
    except WeightsFileError:
        raise
    except Exception as exc:
        raise WeightsFileError(f"{p}: not a readable weights .npz ({exc.__class__.__name__}: {exc})") from exc
    try:
        meta = json.loads(meta_s)
    except json.JSONDecodeError as exc:
        raise WeightsFileError(f"{p}: meta is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise WeightsFileError(f"{p}: not an MLP-MeanVar weights file (format {meta.get('format') if isinstance(meta, dict) else meta!r})")
    if meta.get("version") != FORMAT_VERSION:
        raise WeightsFileError(f"{p}: weights format version {meta.get('version')!r}, this code reads {FORMAT_VERSION}")
    if list(meta.get("feature_names", [])) != list(FEATURE_NAMES):
        raise WeightsFileError(f"{p}: trained on features {meta.get('feature_names')}, this code builds {list(FEATURE_NAMES)}")
    f = len(FEATURE_NAMES)
    want = {"w0": (None, f), "b0": (None,), "w1": (None, None), "b1": (None,), "w2": (2, None), "b2": (2,)}
    h0 = layers["w0"].shape[0] if layers["w0"].ndim == 2 else -1
    h1 = layers["w1"].shape[0] if layers["w1"].ndim == 2 else -1
    want = {"w0": (h0, f), "b0": (h0,), "w1": (h1, h0), "b1": (h1,), "w2": (2, h1), "b2": (2,)}
    for k, shp in want.items():
        if layers[k].shape != shp or h0 <= 0 or h1 <= 0:
            raise WeightsFileError(f"{p}: layer {k} has shape {layers[k].shape}, expected {shp}")
        if not np.all(np.isfinite(layers[k])):
            raise WeightsFileError(f"{p}: layer {k} holds non-finite values")
    scale = meta.get("out_scale")
    if not isinstance(scale, (int, float)) or not scale > 0:
        raise WeightsFileError(f"{p}: out_scale must be a positive number, got {scale!r}")
    return MeanVarWeights(layers={k: v.astype(np.float32) for k, v in layers.items()},
                          out_scale=float(scale), meta=meta)
