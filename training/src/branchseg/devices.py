"""The ``--device`` option: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``, checked against the GPUs."""

from __future__ import annotations

from typing import Any

__all__ = ["DEVICE_HELP", "DeviceError", "device_for", "resolve_device"]

DEVICE_HELP = "auto (the GPU if there is one, else the CPU), cpu, cuda or cuda:N"


class DeviceError(ValueError):
    """A ``--device`` value that is malformed or names a GPU that is not there."""


def resolve_device(
    text: str, cuda_available: bool, cuda_count: int, local_rank: int = 0, world: int = 1
) -> Any:
    """The ``torch.device`` that ``--device text`` means, always with an index on CUDA.

    Parameters
    ----------
    text
        ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.
    cuda_available, cuda_count
        What ``torch.cuda.is_available()`` and ``torch.cuda.device_count()`` say.
    local_rank, world
        This process's place under ``torchrun``: there, ``cuda`` and ``auto`` mean
        ``cuda:LOCAL_RANK`` and ``cuda:N`` is refused.

    Raises
    ------
    DeviceError
        If ``text`` is none of the above or names a GPU that is not there.

    Examples
    --------
    >>> resolve_device("cuda", True, 2)
    device(type='cuda', index=0)
    >>> resolve_device("auto", False, 0)
    device(type='cpu')
    """
    import torch

    spec = text.strip().lower()
    gpus = cuda_count if cuda_available else 0
    if spec == "cpu" or (spec == "auto" and gpus == 0):
        return torch.device("cpu")
    if spec in ("auto", "cuda"):
        index = local_rank if world > 1 else 0
    elif spec.startswith("cuda:") and spec[5:].isdigit():
        index = int(spec[5:])
        if world > 1:
            raise DeviceError(
                f"--device {text}: under torchrun each process takes cuda:LOCAL_RANK; "
                "use --device cuda or auto"
            )
    else:
        raise DeviceError(f"--device must be {DEVICE_HELP}; got {text!r}")
    if gpus == 0:
        raise DeviceError(f"--device {text}: no CUDA GPU is available here; use --device cpu")
    if index >= gpus:
        raise DeviceError(
            f"--device {text}: there is no cuda:{index}; this machine has {gpus} GPU(s), "
            f"cuda:0 to cuda:{gpus - 1}"
        )
    return torch.device("cuda", index)


def device_for(text: str, local_rank: int = 0, world: int = 1) -> Any:
    """:func:`resolve_device` for the GPUs of this machine."""
    import torch

    available = torch.cuda.is_available()
    count = torch.cuda.device_count() if available else 0
    return resolve_device(text, available, count, local_rank, world)
