"""Checkpoints: atomic writes and strict loading that names every mismatch.

A checkpoint is a ``torch.save`` dict. Writing goes to a temporary file ``.NAME.*.tmp`` in the
same folder, flushed and fsynced, then ``os.replace``-d over the target, so a run killed
mid-write leaves the previous checkpoint intact (``os.replace`` is atomic on POSIX and Windows);
:func:`remove_temporaries` deletes what such a kill leaves behind.
"""

from __future__ import annotations

import glob
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from branchseg.constants import CLASS_NAMES, MEAN, STD

__all__ = [
    "CheckpointError",
    "load_checkpoint",
    "load_state_dict_strict",
    "remove_temporaries",
    "save_checkpoint",
    "weights_record",
]


def weights_record(model: nn.Module, config: Any, **extra: Any) -> dict[str, Any]:
    """A weights-only checkpoint (what eval, export, calibrate, average and ``--init`` read):
    the state dict, the ``ModelConfig``, the normalization and the class names, plus ``extra``."""
    return {
        "model": model.state_dict(),
        "config": config.to_dict(),
        "mean": list(MEAN),
        "std": list(STD),
        "class_names": list(CLASS_NAMES),
        **extra,
    }


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or does not fit the model."""


def save_checkpoint(state: Mapping[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(dict(state), fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def remove_temporaries(folder: str | Path, names: Iterable[str]) -> list[Path]:
    """Delete the temporary files that writes of ``names`` killed halfway left in ``folder``.

    They are ``.NAME.*.tmp`` (what :func:`save_checkpoint` writes, and the other files of a
    training run); returns the paths removed.
    """
    stale = sorted(
        p for name in names for p in Path(folder).glob(f".{glob.escape(name)}*.tmp") if p.is_file()
    )
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint dict on the CPU.

    ``weights_only=False`` because the dict holds random-generator states (numpy arrays); only
    load checkpoints you wrote.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # any unpickling failure means the same thing here
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(state, dict) or "model" not in state:
        raise CheckpointError(f"{path} is not a branchseg checkpoint (no 'model' entry)")
    return state


def load_state_dict_strict(model: nn.Module, state: Mapping[str, torch.Tensor]) -> None:
    """Load ``state`` into ``model``; raise naming every missing, unexpected or reshaped key.

    A ``module.`` prefix (a DistributedDataParallel state dict) is accepted.
    """
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module.") :]: v for k, v in state.items()}
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = sorted(
        f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in set(own) & set(state)
        if tuple(state[k].shape) != tuple(own[k].shape)
    )
    problems = []
    if missing:
        problems.append(f"missing keys ({len(missing)}): {', '.join(missing)}")
    if unexpected:
        problems.append(f"unexpected keys ({len(unexpected)}): {', '.join(unexpected)}")
    if shapes:
        problems.append(f"shape mismatches ({len(shapes)}): {'; '.join(shapes)}")
    if problems:
        raise CheckpointError("checkpoint does not fit the model: " + " | ".join(problems))
    model.load_state_dict(state, strict=True)
