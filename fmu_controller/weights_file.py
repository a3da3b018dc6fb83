"""Network files: a trained feature network saved and loaded with torch, the only use of torch.

A trained network is saved with ``torch.save`` as a plain dict of tensors
(named and shaped like a torch module's ``state_dict``: ``layers.0.weight_mu``
of shape ``(out, in)``, ...) and metadata (format tag, version, mode,
architecture), and loaded with ``torch.load(path, weights_only=True)``, which
cannot run code.  torch is imported only when a file is read or written (or
the configuration names one), so the controller needs it only with
``weights_file`` / ``save_weights_file``.  A missing, unreadable or
mismatched file, or torch missing, raises :class:`WeightsFileError`, whose
message names the parameter, the file and the problem.
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

from .config import ConfigError
from .network import Architecture, FeatureNetwork

FILE_FORMAT = "s-dmrac-feature-network"
FILE_VERSION = 1


class WeightsFileError(ConfigError):
    """A network file is missing, unreadable or does not match the configured architecture."""


def require_torch(parameter: str, path: str) -> Any:
    """The torch module, or :class:`WeightsFileError` naming ``parameter`` and saying to install it.

    Called when the configuration is checked (the FMU's initialisation), so a
    run that could not save its network at the end is refused before it starts.
    """
    try:
        import torch
    except ImportError:
        raise WeightsFileError(f"{parameter} = {path!r}: reading and writing network files needs "
                               f"torch, which cannot be imported in this Python; install torch "
                               f"or leave {parameter} empty") from None
    return torch


def save_network(path: str, net: FeatureNetwork) -> None:
    """Write ``net`` to ``path`` atomically (a temporary file renamed over the target)."""
    torch = require_torch("save_weights_file", path)
    payload = {"format": FILE_FORMAT, "version": FILE_VERSION,
               "architecture": net.arch.as_dict(),
               "state": {k: torch.from_numpy(v) for k, v in net.state_arrays().items()}}
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_network(path: str, arch: Architecture, prior_sigma: float,
                 dtype: Any = np.float64) -> FeatureNetwork:
    """Read a network saved by :func:`save_network` that must have architecture ``arch``."""
    if not os.path.isfile(path):
        raise WeightsFileError(f"weights_file {path!r}: no such file")
    torch = require_torch("weights_file", path)
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike
        raise WeightsFileError(f"weights_file {path!r}: not a readable network file "
                               f"({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        raise WeightsFileError(f"weights_file {path!r}: not a {FILE_FORMAT} file")
    if payload.get("version") != FILE_VERSION:
        raise WeightsFileError(f"weights_file {path!r}: format version {payload.get('version')!r}, "
                               f"this controller reads version {FILE_VERSION}")
    saved = payload.get("architecture", {})
    try:
        found = Architecture(str(saved["mode"]), tuple(int(n) for n in saved["hidden"]),
                             int(saved["features"]), str(saved["activation"]))
    except (KeyError, TypeError, ValueError):
        raise WeightsFileError(f"weights_file {path!r}: architecture metadata missing or "
                               f"malformed: {saved!r}") from None
    if found != arch:
        raise WeightsFileError(f"weights_file {path!r} holds a network of {found.describe()}, "
                               f"the configuration needs {arch.describe()}")
    net = FeatureNetwork(arch, prior_sigma, dtype=dtype)
    state = payload.get("state")
    try:
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise ValueError("the state is not a dict of tensors")
        net.load_state_arrays({k: v.detach().to(torch.float64).numpy() for k, v in state.items()})
    except (ValueError, TypeError, RuntimeError) as exc:
        raise WeightsFileError(f"weights_file {path!r}: parameters do not fit {arch.describe()} "
                               f"({exc})") from exc
    if not net.all_finite():
        raise WeightsFileError(f"weights_file {path!r}: the network has non-finite parameters")
    return net
