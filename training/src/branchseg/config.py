"""Model configuration: which network to build, as a small frozen, JSON-ready record.

The paper's family (``arch="ddrnet"``) has three switches, Table 2's a/b/c:

- ``gcblock``: GCNet-S's layout of Golden Cudgel blocks instead of DDRNet-23-slim's residual
  blocks (a);
- ``ssppm``: the Strip-Swift pyramid pooling module instead of DAPPM (b);
- ``bom``: the boundary optimization loss (c). It changes training only, not the network.

The comparison models of Table 4 / Figure 6 (``bisenetv2``, ``deeplabv3``, ``deeplabv3plus``,
``lraspp``) take ``bom`` (a loss choice) but not ``gcblock`` or ``ssppm``, which are set to False
for them whatever was passed.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

#: arch -> output stride: input sizes that are multiples of it keep every feature map an exact
#: power-of-two reduction of the input (the ``branchfilter.stride`` ONNX metadata).
ARCH_STRIDES: dict[str, int] = {
    "ddrnet": 64,
    "bisenetv2": 32,
    "deeplabv3": 8,
    "deeplabv3plus": 16,
    "lraspp": 16,
}
ARCHS: tuple[str, ...] = tuple(ARCH_STRIDES)
COMPARISON_ARCHS: tuple[str, ...] = tuple(a for a in ARCHS if a != "ddrnet")
_SWITCHES: tuple[str, ...] = ("gcblock", "ssppm", "bom")
#: keys ``to_dict`` writes that ``from_dict`` recomputes instead of reading
_DERIVED: frozenset[str] = frozenset({"name", "stride"})


@dataclass(frozen=True)
class ModelConfig:
    """What to build. The default is the paper's full model (all three switches on).

    >>> ModelConfig().name
    'gcblock+ssppm+bom'
    >>> ModelConfig(gcblock=False, ssppm=False, bom=False).name
    'baseline'
    >>> ModelConfig.from_name("ssppm+bom") == ModelConfig(gcblock=False, ssppm=True, bom=True)
    True
    >>> ModelConfig(arch="lraspp").name
    'lraspp+bom'
    """

    gcblock: bool = True
    ssppm: bool = True
    bom: bool = True
    num_classes: int = 2
    arch: str = "ddrnet"

    def __post_init__(self) -> None:
        if self.arch not in ARCH_STRIDES:
            raise ValueError(f"unknown arch {self.arch!r}; expected one of {', '.join(ARCHS)}")
        for switch in _SWITCHES:
            if not isinstance(getattr(self, switch), bool):
                raise TypeError(f"{switch} must be a bool, got {getattr(self, switch)!r}")
        if isinstance(self.num_classes, bool) or not isinstance(self.num_classes, int):
            raise TypeError(f"num_classes must be an int, got {self.num_classes!r}")
        if self.num_classes < 2:
            raise ValueError(f"num_classes must be at least 2, got {self.num_classes}")
        if self.arch != "ddrnet":
            # The switches a and b are parts of the paper's network; a comparison model has neither.
            object.__setattr__(self, "gcblock", False)
            object.__setattr__(self, "ssppm", False)

    @property
    def name(self) -> str:
        """``"baseline"``, ``"gcblock+ssppm"``, ...; comparison models: ``"lraspp+bom"``, ..."""
        if self.arch != "ddrnet":
            return self.arch + ("+bom" if self.bom else "")
        parts = [s for s in _SWITCHES if getattr(self, s)]
        return "+".join(parts) if parts else "baseline"

    @property
    def stride(self) -> int:
        """Input height and width must be multiples of this for exact feature-map alignment."""
        return ARCH_STRIDES[self.arch]

    @classmethod
    def from_name(cls, name: str, num_classes: int = 2) -> ModelConfig:
        """Inverse of :attr:`name`: ``"baseline"``, ``"gcblock+bom"``, ``"deeplabv3"``, ..."""
        parts = name.strip().lower().split("+")
        arch = "ddrnet"
        if parts[0] in COMPARISON_ARCHS:
            arch = parts.pop(0)
        elif parts == ["baseline"]:
            parts = []
        allowed = ("bom",) if arch != "ddrnet" else _SWITCHES
        unknown = [p for p in parts if p not in allowed]
        if unknown or len(set(parts)) != len(parts):
            choices = ", ".join(c.name for c in all_configs())
            raise ValueError(f"unknown model name {name!r}; examples: {choices}")
        switches = {s: s in parts for s in _SWITCHES}
        return cls(arch=arch, num_classes=num_classes, **switches)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields plus the derived ``name`` and ``stride`` (for the record)."""
        out: dict[str, Any] = dataclasses.asdict(self)
        out["name"] = self.name
        out["stride"] = self.stride
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error, derived keys are checked."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - fields - _DERIVED
        if unknown:
            raise ValueError(f"unknown ModelConfig keys: {sorted(unknown)}")
        config = cls(**{k: v for k, v in data.items() if k in fields})
        for key in _DERIVED & set(data):
            if data[key] != getattr(config, key):
                raise ValueError(
                    f"ModelConfig {key} {data[key]!r} does not match its fields "
                    f"({getattr(config, key)!r})"
                )
        return config


def ablation_configs(num_classes: int = 2) -> list[ModelConfig]:
    """The 8 switch combinations, in Table 2's row order, then a+c (which has no row)."""
    order = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 1, 1), (1, 0, 1)]
    return [
        ModelConfig(gcblock=bool(a), ssppm=bool(b), bom=bool(c), num_classes=num_classes)
        for a, b, c in order
    ]


def all_configs(num_classes: int = 2) -> list[ModelConfig]:
    """The 8 ablation configurations, then each comparison model (without BOM)."""
    comparison = [ModelConfig(arch=a, bom=False, num_classes=num_classes) for a in COMPARISON_ARCHS]
    return list(itertools.chain(ablation_configs(num_classes), comparison))
