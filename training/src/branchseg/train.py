"""``branchseg train``: the paper's training recipe (section 3.1.2), resumable.

SGD with momentum and weight decay, a poly learning-rate schedule over all iterations, batch
size 4, augmentation (random resize, rotation, crop, flip, photometric), early stopping on the
validation mIoU (patience 50 epochs, minimum improvement 0.001), fixed seeds, mixed precision on
CUDA (bfloat16 autocast on the CPU on request).

Before the first step every image and mask of the training and validation splits is read and
checked (:mod:`branchseg.data.check`): all problems are reported at once, exit code 2.

Every epoch (and every ``--checkpoint-minutes``) ``OUT/last.pt`` is written atomically with what
resuming needs: the model, optimizer, scheduler, grad scaler, every random state, the
early-stopping counters and the metric history. ``OUT/best.pt`` holds the best validation
model's weights only (with its configuration, normalization and class names), which is what
``eval``, ``calibrate``, ``export``, ``average`` and ``--init`` read. ``--resume`` continues a
killed run at the batch where its last checkpoint was taken; because sample order and
augmentation are functions of ``(seed, epoch, index)``, the continuation is the one the
uninterrupted run would have computed (bit for bit on the CPU). ``OUT/metrics.csv``,
TensorBoard events in ``OUT/tb`` and ``OUT/training_curves.png`` are rewritten from the
checkpoint's history on resume, so no row is duplicated. Ctrl-C (SIGINT) or SIGTERM finishes the
step, saves ``OUT/last.pt`` and exits with 130 or 143, saying how to resume; a second one stops
at once. A run never writes into an ``OUT`` holding another run's checkpoints unless
``--resume`` or ``--overwrite`` says so.

Multi-GPU: ``torchrun --nproc-per-node N -m branchseg train ...`` runs DistributedDataParallel
(NCCL on CUDA, gloo on the CPU); without ``torchrun`` it is a single process.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import shlex
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from branchseg.cli import add_mask_values, make_parser, message, program, to_json
from branchseg.devices import DEVICE_HELP

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = ["Interrupted", "UsageError", "boundary_weight", "build_parser", "main", "train"]

CSV_FIELDS = (
    "epoch",
    "step",
    "lr",
    "loss",
    "loss_seg",
    "loss_aux",
    "loss_boundary",
    "val_mIoU",
    "val_mAcc",
    "val_aAcc",
    "best_mIoU",
    "epoch_seconds",
)


#: the files of a run in OUT (``--overwrite`` deletes them, and the ``tb`` folder)
RUN_FILES = (
    "last.pt",
    "best.pt",
    "metrics.csv",
    "training_curves.png",
    "summary.json",
    "args.json",
)


class UsageError(ValueError):
    """A bad command-line value (reported in one line, exit code 2)."""


class Interrupted(BaseException):
    """SIGINT or SIGTERM stopped the run; the message says what was saved.

    A ``BaseException``, like ``KeyboardInterrupt``: no ``except Exception`` swallows it.
    """

    def __init__(self, signum: int, text: str) -> None:
        super().__init__(f"{signal.Signals(signum).name}: {text}")
        self.signum = signum


class _Signals:
    """Catches SIGINT (Ctrl-C) and SIGTERM while training.

    Once the loop sets ``defer``, a signal is only noted (``signum``): the loop finishes its step,
    saves and raises :class:`Interrupted`. Before that, and at a second signal, the handler
    raises :class:`Interrupted` at once. Outside the main thread it installs nothing.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.defer = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *_: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, _frame: object) -> None:
        if not self.defer and self.signum is None:
            raise Interrupted(signum, "stopped outside the training steps; nothing saved")
        if self.signum is not None:
            raise Interrupted(signum, "stopped at once; nothing saved since the last checkpoint")
        self.signum = signum
        print(
            f"\nbranchseg train: {signal.Signals(signum).name}: finishing this step, then saving "
            "(signal again to stop at once, unsaved)",
            file=sys.stderr,
            flush=True,
        )


@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _parse_crop(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        vals = [int(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"crop must be N or HxW, got {text!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"crop must be N or HxW with positive sizes, got {text!r}")
    return vals[0], vals[1]


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg train``."""
    p = make_parser("train", __doc__.splitlines()[0].split(": ", 1)[1])
    d = p.add_argument_group("data")
    d.add_argument("--data", type=Path, required=True, help="data set root")
    d.add_argument("--format", choices=("folder", "voc"), default="folder", help="data set layout")
    add_mask_values(d)
    d.add_argument("--train-split", default="train", help="split to train on")
    d.add_argument("--val-split", default="val", help="split to validate on")
    d.add_argument("--crop", type=_parse_crop, default="320", help="training crop N or HxW")
    d.add_argument(
        "--scale",
        type=float,
        nargs=2,
        default=(0.5, 2.0),
        metavar=("LOW", "HIGH"),
        help="random resize factors",
    )
    d.add_argument("--rotate", type=float, default=15.0, help="largest rotation, degrees")
    d.add_argument("--no-colour", action="store_true", help="no photometric augmentation")
    d.add_argument("--workers", type=int, default=2, help="data loader processes (0: none)")
    m = p.add_argument_group("model")
    m.add_argument(
        "--model",
        default="gcblock+ssppm+bom",
        help="model configuration: baseline, gcblock, ssppm, bom joined by + (see params)",
    )
    o = p.add_argument_group("optimization")
    o.add_argument("--epochs", type=int, default=800, help="passes over the training split")
    o.add_argument("--batch-size", type=int, default=4, help="images per step and process")
    o.add_argument(
        "--optimizer",
        choices=("sgd", "adamw"),
        default="sgd",
        help="sgd (the paper: momentum, weight decay) or adamw (betas 0.9/0.999, decoupled "
        "weight decay; converges in far fewer steps from scratch)",
    )
    o.add_argument("--lr", type=float, default=0.01, help="peak learning rate")
    o.add_argument("--momentum", type=float, default=0.9, help="SGD momentum")
    o.add_argument("--weight-decay", type=float, default=5e-4, help="weight decay")
    o.add_argument("--poly-power", type=float, default=0.9, help="power of the poly schedule")
    o.add_argument("--patience", type=int, default=50, help="early stopping: epochs")
    o.add_argument("--min-delta", type=float, default=0.001, help="early stopping: mIoU gain")
    o.add_argument(
        "--boundary-start",
        type=int,
        default=0,
        help="optimizer steps trained without BOM's boundary loss before it is switched on "
        "(0: from the first step, as the paper)",
    )
    o.add_argument(
        "--boundary-warmup",
        type=int,
        default=0,
        help="steps over which BOM's boundary-loss weight then rises linearly to its full "
        "value (0: full weight at once, as the paper)",
    )
    o.add_argument(
        "--boundary-weight",
        type=float,
        default=5.0,
        help="BOM's full boundary-loss weight (the paper's; it only acts on models with bom "
        "in --model)",
    )
    o.add_argument(
        "--amp",
        choices=("auto", "on", "off"),
        default="auto",
        help="mixed precision; auto: on for CUDA only",
    )
    o.add_argument(
        "--channels-last",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="train in the NHWC memory layout (the same network and arithmetic; 2.2 s against "
        "2.5 s a step at batch 4 and 384-pixel crops on one CPU thread)",
    )
    o.add_argument(
        "--freeze-bn",
        action="store_true",
        help="keep every BatchNorm in eval mode (its running statistics fixed; its scale and "
        "shift still learn): for fine-tuning on small data, whose batch statistics are noisy",
    )
    o.add_argument("--seed", type=int, default=0, help="seed of sample order and augmentation")
    r = p.add_argument_group("run")
    r.add_argument("--out", type=Path, required=True, help="run folder")
    r.add_argument("--resume", action="store_true", help="continue the run in OUT (OUT/last.pt)")
    r.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in OUT (its checkpoints, metrics, curves, tb/)",
    )
    r.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="fine-tune: start from this checkpoint's weights (training form) with a fresh "
        "optimizer, schedule and step count; the start is validated first and stays best.pt "
        "unless training beats it (default: random weights)",
    )
    r.add_argument("--device", default="auto", help=DEVICE_HELP)
    r.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)"
    )
    r.add_argument(
        "--checkpoint-minutes",
        type=float,
        default=10.0,
        help="also save OUT/last.pt within an epoch this often (0: after every step)",
    )
    r.add_argument("--val-every", type=int, default=1, help="validate every N epochs")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.add_argument(
        "--log-every",
        type=int,
        default=100,
        help="without a progress bar: a log line every N steps (0: none)",
    )
    return p


def _check_args(a: argparse.Namespace) -> None:
    if a.epochs < 1 or a.batch_size < 1:
        raise UsageError("--epochs and --batch-size must be positive")
    if a.lr <= 0 or a.weight_decay < 0 or not 0 <= a.momentum < 1 or a.poly_power < 0:
        raise UsageError(
            "need --lr > 0, --weight-decay >= 0, 0 <= --momentum < 1, --poly-power >= 0"
        )
    if a.resume and a.init is not None:
        raise UsageError("--init starts a new run from weights, --resume continues one: not both")
    if a.resume and a.overwrite:
        raise UsageError("--overwrite replaces the run in --out, --resume continues it: not both")
    if a.boundary_warmup < 0 or a.boundary_start < 0 or not a.boundary_weight >= 0:
        raise UsageError("--boundary-start, --boundary-warmup and --boundary-weight must be >= 0")
    if a.patience < 1 or a.min_delta < 0 or a.val_every < 1 or a.workers < 0:
        raise UsageError("need --patience >= 1, --min-delta >= 0, --val-every >= 1, --workers >= 0")
    if not 0 < a.scale[0] <= a.scale[1]:
        raise UsageError(f"--scale must be 0 < LOW <= HIGH, got {a.scale}")
    if a.checkpoint_minutes < 0:
        raise UsageError("--checkpoint-minutes must be >= 0 (0: after every step)")
    if a.resume and not (a.out / "last.pt").is_file():
        raise UsageError(f"--resume: no checkpoint at {a.out / 'last.pt'}")
    held = [n for n in ("last.pt", "best.pt") if (a.out / n).is_file()]
    if held and not (a.resume or a.overwrite):
        raise UsageError(
            f"{a.out} already holds a run ({', '.join(held)}): --resume continues it, "
            "--overwrite replaces it, or choose another --out"
        )
    if a.overwrite and a.init is not None and a.init.resolve().parent == a.out.resolve():
        if a.init.name in RUN_FILES:
            raise UsageError(f"--overwrite would delete --init {a.init}: copy it elsewhere first")


def _prepare_out(out: Path, overwrite: bool) -> None:
    """Create ``out``; with ``overwrite`` delete the run in it; delete a killed save's leftovers."""
    out.mkdir(parents=True, exist_ok=True)
    if overwrite:
        for name in RUN_FILES:
            (out / name).unlink(missing_ok=True)
        shutil.rmtree(out / "tb", ignore_errors=True)
    from branchseg.checkpoint import remove_temporaries

    stale = remove_temporaries(out, RUN_FILES)
    if stale:
        names = ", ".join(p.name for p in stale)
        print(f"removed {len(stale)} temporary file(s) of a save killed halfway: {names}")


def _resume_command(argv: list[str] | None) -> str:
    """The command that continues the run ``argv`` started (without ``--init``)."""
    if argv is None:
        return "the same command with --resume"
    kept, skip = [], False
    for arg in argv:
        if skip or arg == "--overwrite" or arg.startswith("--init="):
            skip = False
            continue
        if arg == "--init":
            skip = True
            continue
        kept.append(arg)
    return f"{program()} train {shlex.join(kept)}" + ("" if "--resume" in kept else " --resume")


def _init_dist(device_arg: str) -> tuple[_Dist, torch.device]:
    import torch
    import torch.distributed as dist

    from branchseg.devices import DeviceError, device_for

    env = os.environ
    world = int(env.get("WORLD_SIZE", "1"))
    info = _Dist(int(env.get("RANK", "0")), world, int(env.get("LOCAL_RANK", "0")))
    try:
        device = device_for(device_arg, info.local_rank, info.world)
    except DeviceError as exc:
        raise UsageError(str(exc)) from None
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return info, device


def _rng_state() -> dict[str, Any]:
    import random

    import numpy as np
    import torch

    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - the global one, for third-party code
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    import random

    import numpy as np
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _seed_everything(seed: int) -> None:
    import random

    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - our own code uses seeded Generators
    torch.manual_seed(seed)


def _worker_init(_: int) -> None:
    import cv2
    import torch

    cv2.setNumThreads(1)  # a loader worker is one process: no nested OpenCV pool
    torch.set_num_threads(1)
    # Ctrl-C reaches every process of the terminal's group; the main process alone handles it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_context() -> Any:
    """The start method for data-loader workers: ``forkserver`` where available.

    A worker forked from this process can inherit a lock held by one of its threads
    (TensorBoard's writer, OpenMP pools) and hang; that happened here at an epoch start.
    """
    import multiprocessing as mp

    methods = mp.get_all_start_methods()
    return mp.get_context("forkserver" if "forkserver" in methods else methods[0])


def _poly(total_steps: int, power: float):
    def factor(step: int) -> float:
        return max(0.0, 1.0 - step / total_steps) ** power

    return factor


def boundary_weight(step: int, start: int, warmup: int, full: float) -> float:
    """BOM's loss weight at (0-based) ``step``: 0 before ``start``, then a linear ramp to ``full``.

    Why: BOM's edge probability is the prediction's entropy, and the loss wants it low on every
    non-edge pixel. An untrained network that has settled on "background everywhere" would have
    to pass through high entropy to turn a branch pixel around, which that term punishes: from
    scratch on our synthetic data the full term from step 0 kept the prediction all background
    (validation mIoU 45.2 % = background IoU only after 500 steps, SGD and AdamW alike). Letting
    cross-entropy shape the prediction first and adding BOM later avoids the trap.

    >>> [boundary_weight(s, 2, 4, 5.0) for s in range(8)]
    [0.0, 0.0, 1.25, 2.5, 3.75, 5.0, 5.0, 5.0]
    >>> boundary_weight(0, 0, 0, 5.0)
    5.0
    """
    if step < start:
        return 0.0
    return full if warmup <= 0 else full * min(1.0, (step - start + 1) / warmup)


def _write_csv(path: Path, history: list[dict[str, Any]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        writer.writeheader()
        for row in history:
            writer.writerow({k: row.get(k, "") for k in CSV_FIELDS})
    os.replace(tmp, path)


def plot_curves(history: list[dict[str, Any]], path: Path, title: str = "") -> None:
    """Training loss, validation mIoU and learning rate per epoch as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in history]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for key, style in (
        ("loss", "-"),
        ("loss_seg", "--"),
        ("loss_aux", ":"),
        ("loss_boundary", "-."),
    ):
        vals = [r.get(key) for r in history]
        if any(v not in (None, "") for v in vals):
            axes[0].plot(
                ep, [float(v) if v not in (None, "") else math.nan for v in vals], style, label=key
            )
    axes[0].set(title="training loss", xlabel="epoch")
    axes[0].legend(fontsize=7)
    val = [
        (r["epoch"], 100 * float(r["val_mIoU"]))
        for r in history
        if r.get("val_mIoU") not in (None, "")
    ]
    if val:
        axes[1].plot([e for e, _ in val], [v for _, v in val], "o-", ms=3)
    axes[1].set(title="validation mIoU (%)", xlabel="epoch")
    axes[2].plot(ep, [float(r["lr"]) for r in history])
    axes[2].set(title="learning rate", xlabel="epoch")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, path)


def train(
    args: argparse.Namespace, argv: list[str] | None = None, data: tuple[Any, Any] | None = None
) -> dict[str, Any]:
    """Run (or resume) training as ``args`` describe; return the final summary.

    ``argv``, the command line ``args`` came from, makes the resume hint of an interrupted run
    exact. ``data`` is the training and validation split, already checked (``finetune`` passes
    them); by default they are opened and checked here.

    Raises
    ------
    Interrupted
        On SIGINT or SIGTERM, after saving ``OUT/last.pt`` if a step was done.
    """
    _check_args(args)
    with _Signals() as signals:
        return _run(args, argv, data, signals)


def _open_data(args: argparse.Namespace, info: _Dist) -> tuple[Any, Any]:
    """The training and validation splits, every file read and checked (on rank 0) first."""
    import torch.distributed as dist

    from branchseg.data import DatasetError
    from branchseg.data.check import open_checked
    from branchseg.data.sources import open_split

    splits = [args.train_split, args.val_split]
    shared: list[Any] = [None, None]  # the mask convention chosen, or the error
    if info.main:
        try:
            progress = False if args.quiet else None  # None: on a terminal
            checked = open_checked(
                args.data, args.format, splits, args.mask_values, progress=progress
            )
            shared = [checked.mask_values, None]
            print(checked.summary, flush=True)
        except DatasetError as exc:
            shared = [None, str(exc)]
    if info.world > 1:
        dist.broadcast_object_list(shared, src=0)
    if shared[1] is not None:
        raise DatasetError(shared[1])
    if info.main:
        return checked.splits[args.train_split], checked.splits[args.val_split]
    train_src, val_src = (open_split(args.data, args.format, s, shared[0]) for s in splits)
    return train_src, val_src


def _run(
    args: argparse.Namespace, argv: list[str] | None, data: Any, signals: _Signals
) -> dict[str, Any]:
    """:func:`train`, with ``signals`` caught."""
    import torch
    import torch.distributed as dist
    from torch import nn
    from torch.utils.data import DataLoader

    from branchseg.checkpoint import (
        load_checkpoint,
        load_state_dict_strict,
        save_checkpoint,
        weights_record,
    )
    from branchseg.config import ModelConfig
    from branchseg.constants import CLASS_NAMES, IGNORE_INDEX, MEAN, STD
    from branchseg.data.augment import Augment
    from branchseg.data.torch_data import AugmentedDataset, EpochSampler
    from branchseg.losses import SegmentationLoss
    from branchseg.models import build_model, count_parameters

    if args.threads:
        torch.set_num_threads(args.threads)
    info, device = _init_dist(args.device)
    try:
        config = ModelConfig.from_name(args.model)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out: Path = args.out
    _seed_everything(args.seed)
    train_src, val_src = data if data is not None else _open_data(args, info)
    if info.main:
        _prepare_out(out, args.overwrite)
    augment = Augment(
        crop=args.crop, scale=tuple(args.scale), rotate=args.rotate, colour=not args.no_colour
    )
    dataset = AugmentedDataset(train_src, augment, MEAN, STD, args.seed)
    try:
        sampler = EpochSampler(len(dataset), args.batch_size, args.seed, info.rank, info.world)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    steps_per_epoch = sampler.batches_per_epoch
    total_steps = steps_per_epoch * args.epochs

    layout = torch.channels_last if args.channels_last else torch.contiguous_format
    model = build_model(config).to(device, memory_format=layout)
    criterion = SegmentationLoss(
        config.bom, ignore_index=IGNORE_INDEX, boundary_weight=args.boundary_weight
    )
    full_boundary = criterion.boundary_weight
    optimizer: torch.optim.Optimizer
    if args.optimizer == "adamw":
        optimizer = torch.optim.AdamW(
            model.parameters(), lr=args.lr, weight_decay=args.weight_decay
        )
    else:
        optimizer = torch.optim.SGD(
            model.parameters(), lr=args.lr, momentum=args.momentum, weight_decay=args.weight_decay
        )
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _poly(total_steps, args.poly_power))
    use_amp = args.amp == "on" or (args.amp == "auto" and device.type == "cuda")
    amp_dtype = torch.float16 if device.type == "cuda" else torch.bfloat16
    scaler = torch.amp.GradScaler(device.type, enabled=use_amp and amp_dtype == torch.float16)

    state: dict[str, Any] = {
        "epoch": 0,  # epoch in progress (0-based)
        "batch": 0,  # batches of it already done
        "step": 0,
        "sums": {},
        "best_mIoU": -1.0,
        "best_epoch": -1,
        "bad_epochs": 0,
        "history": [],
        "stopped_early": False,
    }
    if args.resume:
        ckpt = load_checkpoint(out / "last.pt")
        if ckpt.get("config") != config.to_dict():
            raise UsageError(
                f"--resume: checkpoint is a {ckpt.get('config')} model, not {config.to_dict()}"
            )
        load_state_dict_strict(model, ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        scaler.load_state_dict(ckpt["scaler"])
        state = ckpt["train_state"]
        _set_rng_state(ckpt["rng"])
    elif args.init is not None:
        load_state_dict_strict(model, load_checkpoint(args.init)["model"])
        state["start_mIoU"] = float(
            _scores(model, val_src, device, info, MEAN, STD, CLASS_NAMES)["mIoU"]
        )
        state["best_mIoU"] = state["start_mIoU"]

    net: nn.Module = model
    if info.world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )

    def weights() -> dict[str, Any]:
        """What best.pt holds."""
        best = {"epoch": state["best_epoch"] + 1, "val_mIoU": state["best_mIoU"]}
        return weights_record(model, config, best=best)

    def save_last() -> None:
        """last.pt: the weights and everything else resuming needs."""
        save_checkpoint(
            {
                **weights(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "scaler": scaler.state_dict(),
                "train_state": state,
                "rng": _rng_state(),
                "args": {k: str(v) for k, v in vars(args).items()},
            },
            out / "last.pt",
        )

    def stop(where: str) -> Interrupted:
        """Save (rank 0) and the :class:`Interrupted` that ends the run."""
        assert signals.signum is not None
        if info.main:
            save_last()
        return Interrupted(
            signals.signum,
            f"interrupted {where} (step {state['step']}); saved {out / 'last.pt'}. "
            f"Continue with:\n  {_resume_command(argv)}",
        )

    if info.main and "start_mIoU" in state and not args.resume:
        save_checkpoint(weights(), out / "best.pt")  # the start, until training beats it
        print(f"start ({args.init}): val mIoU {100 * state['start_mIoU']:.2f}%", flush=True)
    if info.main:
        n = torch.get_num_threads()
        threads = f", {n} thread{'s' if n > 1 else ''}" if device.type == "cpu" else ""
        print(
            f"training {config.name} ({count_parameters(model) / 1e6:.2f} M parameters) on "
            f"{device}{threads}: {len(train_src)} training and {len(val_src)} validation "
            f"images, {steps_per_epoch} steps per epoch, epochs {state['epoch'] + 1} to "
            f"{args.epochs}; writing to {out}",
            flush=True,
        )

    writer = None
    if info.main:
        from torch.utils.tensorboard import SummaryWriter

        # purge_step drops the events a killed run logged after its checkpoint's step.
        purge = state["step"] + 1 if args.resume else None
        writer = SummaryWriter(str(out / "tb"), purge_step=purge)
        (out / "args.json").write_text(to_json({k: str(v) for k, v in vars(args).items()}))
        if args.resume:
            _write_csv(out / "metrics.csv", state["history"])

    def stopping() -> bool:
        """Whether a signal came (to any process: they all stop at the same step)."""
        if info.world == 1:
            return signals.signum is not None
        flag = torch.tensor([signals.signum or 0], device=device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        signals.signum = int(flag.item()) or None
        return signals.signum is not None

    from tqdm import tqdm

    quiet = args.quiet or not sys.stderr.isatty() or not info.main
    last_save = time.monotonic()
    signals.defer = True
    try:
        while state["epoch"] < args.epochs and not state["stopped_early"]:
            epoch = state["epoch"]
            dataset.set_epoch(epoch)
            sampler.set_epoch(epoch, state["batch"])
            loader = DataLoader(
                dataset,
                batch_size=args.batch_size,
                sampler=sampler,
                num_workers=args.workers,
                drop_last=True,
                worker_init_fn=_worker_init if args.workers else None,
                multiprocessing_context=_worker_context() if args.workers else None,
                pin_memory=device.type == "cuda",
            )
            net.train()
            if args.freeze_bn:
                for module in model.modules():
                    if isinstance(module, nn.modules.batchnorm._BatchNorm):
                        module.eval()
            t0 = time.monotonic()
            bar = tqdm(
                loader, total=len(loader), disable=quiet, desc=f"epoch {epoch + 1}/{args.epochs}"
            )
            for x, y in bar:
                x = x.to(device, memory_format=layout, non_blocking=True)
                y = y.to(device, non_blocking=True)
                with torch.autocast(device.type, dtype=amp_dtype, enabled=use_amp):
                    outputs = net(x)
                outputs = tuple(o.float() if o is not None else None for o in outputs)
                criterion.boundary_weight = boundary_weight(
                    state["step"], args.boundary_start, args.boundary_warmup, full_boundary
                )
                loss, parts = criterion(outputs, y)
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()
                scheduler.step()
                state["step"] += 1
                state["batch"] += 1
                for k, v in parts.items():
                    state["sums"][k] = state["sums"].get(k, 0.0) + float(v)
                if writer is not None:
                    writer.add_scalar("train/loss_step", parts["total"], state["step"])
                lr = scheduler.get_last_lr()[0]
                bar.set_postfix(loss=f"{parts['total']:.4f}", lr=f"{lr:.2e}")
                if quiet and info.main and args.log_every and state["step"] % args.log_every == 0:
                    print(
                        f"epoch {epoch + 1} step {state['step']}/{total_steps} "
                        f"loss {parts['total']:.4f} lr {lr:.2e} {time.monotonic() - t0:.0f}s",
                        flush=True,
                    )
                if state["batch"] < steps_per_epoch:
                    if stopping():
                        raise stop(f"in epoch {epoch + 1}")
                    due = time.monotonic() - last_save >= args.checkpoint_minutes * 60
                    if info.main and due:
                        assert writer is not None
                        writer.flush()  # events up to the checkpoint survive a kill
                        save_last()
                        last_save = time.monotonic()
            bar.close()
            row = _end_epoch(state, args, info, device, model, val_src, steps_per_epoch, scheduler)
            # Wall time of this process for the epoch (after a resume: the part it ran).
            row["epoch_seconds"] = state["history"][-1]["epoch_seconds"] = round(
                time.monotonic() - t0, 2
            )
            if info.main:
                assert writer is not None
                _log_epoch(writer, out, state, row, config)
                if row.get("improved"):
                    save_checkpoint(weights(), out / "best.pt")
                last_save = time.monotonic()
                print(_summary_line(row, args.epochs), flush=True)
            if state["epoch"] < args.epochs and not state["stopped_early"] and stopping():
                raise stop(f"after epoch {epoch + 1}")
            if info.main:
                save_last()
    finally:
        signals.defer = False
        if writer is not None:
            writer.close()
    summary = {
        "start_mIoU": state.get("start_mIoU"),
        "epochs_run": state["epoch"],
        "steps": state["step"],
        "best_mIoU": state["best_mIoU"],
        "best_epoch": state["best_epoch"] + 1,
        "stopped_early": state["stopped_early"],
    }
    if info.main:
        (out / "summary.json").write_text(to_json(summary))
        why = "stopped early" if state["stopped_early"] else f"{state['epoch']} epochs"
        when = f"epoch {state['best_epoch'] + 1}" if state["best_epoch"] >= 0 else "the start"
        print(
            f"done ({why}): best val mIoU {100 * max(state['best_mIoU'], 0):.2f}% ({when}) in "
            f"{out / 'best.pt'}; resumable state in {out / 'last.pt'}; curves in "
            f"{out / 'training_curves.png'} and {out / 'metrics.csv'}, TensorBoard logs in "
            f"{out / 'tb'}",
            flush=True,
        )
    if info.world > 1:
        dist.barrier()
    return summary


def _end_epoch(
    state: dict[str, Any],
    args: argparse.Namespace,
    info: _Dist,
    device: torch.device,
    model: nn.Module,
    val_src: Any,
    steps_per_epoch: int,
    scheduler: Any,
) -> dict[str, Any]:
    """Average the epoch's losses, validate, update early stopping; advance ``state``."""
    import torch
    import torch.distributed as dist

    from branchseg.constants import CLASS_NAMES, MEAN, STD

    sums = dict(state["sums"])
    if info.world > 1:
        keys = sorted(sums)
        t = torch.tensor([sums[k] for k in keys], dtype=torch.float64, device=device)
        dist.all_reduce(t)
        sums = {k: float(v) / info.world for k, v in zip(keys, t.tolist(), strict=True)}
    epoch = state["epoch"]
    row: dict[str, Any] = {
        "epoch": epoch + 1,
        "step": state["step"],
        "lr": scheduler.get_last_lr()[0],
    }
    for k, v in sums.items():
        row["loss" if k == "total" else f"loss_{k}"] = v / steps_per_epoch
    last = epoch + 1 == args.epochs
    if (epoch + 1) % args.val_every == 0 or last:
        s = _scores(model, val_src, device, info, MEAN, STD, CLASS_NAMES)
        row.update(val_mIoU=s["mIoU"], val_mAcc=s["mAcc"], val_aAcc=s["aAcc"])
        if s["mIoU"] > state["best_mIoU"] + args.min_delta:
            state.update(best_mIoU=s["mIoU"], best_epoch=epoch, bad_epochs=0)
            row["improved"] = True
        else:
            state["bad_epochs"] += args.val_every
            if state["bad_epochs"] >= args.patience:
                state["stopped_early"] = True
    row["best_mIoU"] = state["best_mIoU"]
    state["history"].append({k: v for k, v in row.items() if k != "improved"})
    state.update(epoch=epoch + 1, batch=0, sums={})
    return row


def _scores(
    model: nn.Module,
    val_src: Any,
    device: torch.device,
    info: _Dist,
    mean: tuple[float, ...],
    std: tuple[float, ...],
    class_names: tuple[str, ...],
) -> dict[str, Any]:
    """Validation metrics of ``model`` (eval mode; summed over the processes)."""
    import torch
    import torch.distributed as dist

    from branchseg.evaluate import evaluate_torch
    from branchseg.metrics import scores

    model.eval()
    cm = evaluate_torch(
        model, val_src, mean, std, model.stride, device, rank=info.rank, world=info.world
    )
    if info.world > 1:
        t = torch.from_numpy(cm).to(device)
        dist.all_reduce(t)
        cm = t.cpu().numpy()
    return scores(cm, class_names)


def _log_epoch(
    writer: Any, out: Path, state: dict[str, Any], row: dict[str, Any], config: Any
) -> None:
    for k, v in row.items():
        if k not in ("epoch", "step", "improved") and v not in (None, ""):
            writer.add_scalar(f"epoch/{k}", float(v), state["step"])
    writer.flush()
    _write_csv(out / "metrics.csv", state["history"])
    plot_curves(state["history"], out / "training_curves.png", title=f"{config.name}: {out}")


def _summary_line(row: dict[str, Any], epochs: int) -> str:
    parts = [
        f"epoch {row['epoch']}/{epochs}",
        f"step {row['step']}",
        f"loss {row.get('loss', math.nan):.4f}",
    ]
    if "val_mIoU" in row:
        parts.append(f"val mIoU {100 * row['val_mIoU']:.2f}%")
    parts.append(f"best {100 * max(row['best_mIoU'], 0):.2f}%")
    parts.append(f"{row['epoch_seconds']:.0f}s")
    return " | ".join(parts)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    from branchseg.checkpoint import CheckpointError
    from branchseg.data import DatasetError

    try:
        train(args, argv)
    except (UsageError, DatasetError, CheckpointError) as exc:
        print(f"branchseg train: error: {message(exc)}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"branchseg train: {exc}", file=sys.stderr)
        return 128 + exc.signum
    finally:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
