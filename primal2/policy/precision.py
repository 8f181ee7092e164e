"""Numeric precision of the network's convolutions, and what the CPU can do in bfloat16.

``planner.precision`` and ``learner.precision`` are ``float32`` or ``bfloat16``. How bfloat16
runs depends on the CPU, and no choice here ever fails for lack of an instruction set:

- **native**: the CPU has bfloat16 dot-product units (AVX512-BF16 or AMX). oneDNN runs the
  convolutions on them, 2.5-4.5x faster than float32.
- **emulated**: no bfloat16 units, but oneDNN's bfloat16 kernels run (they need AVX512BW, VL and
  DQ, or AVX-NE-CONVERT). Slower than float32; one warning says so.
- **eager**: neither (an AVX2-only CPU, for example). oneDNN refuses to pack bfloat16 weights
  here, so the inference snapshot runs its convolutions as plain PyTorch bfloat16 convolutions
  instead, with the same arithmetic (bfloat16 inputs and weights, float32 accumulation) and
  several times slower than float32; one warning says so and names float32 as the fast choice.

What the CPU has comes from ``/proc/cpuinfo`` where it exists (Linux), else from torch's own
queries (``torch.cpu._is_avx512_bf16_supported``, ``torch.backends.cpu.get_cpu_capability``).
Everything that decides takes a :class:`CpuFeatures` argument, so tests can choose the CPU.
"""

from __future__ import annotations

import enum
import functools
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from primal2.policy.config import Precision

#: The dtype of each arithmetic of the convolutional torso (``learner.precision``,
#: ``planner.precision``).
PRECISIONS = {Precision.float32: torch.float32, Precision.bfloat16: torch.bfloat16}

_CPUINFO = Path("/proc/cpuinfo")


class Bfloat16Path(enum.Enum):
    """How bfloat16 convolutions run on a CPU (see the module docstring)."""

    native = "native"
    emulated = "emulated"
    eager = "eager"


@dataclass(frozen=True)
class CpuFeatures:
    """What a CPU offers for bfloat16.

    Attributes:
        bf16_units: bfloat16 dot-product units (AVX512-BF16 or AMX-BF16): bfloat16 is fast.
        onednn_bf16: oneDNN's bfloat16 kernels run (AVX512BW + AVX512VL + AVX512DQ, or
            AVX-NE-CONVERT), natively or emulated.
    """

    bf16_units: bool
    onednn_bf16: bool

    @property
    def bfloat16_path(self) -> Bfloat16Path:
        """How bfloat16 convolutions run on this CPU."""
        if self.bf16_units and self.onednn_bf16:
            return Bfloat16Path.native
        if self.onednn_bf16:
            return Bfloat16Path.emulated
        return Bfloat16Path.eager

    @classmethod
    def from_flags(cls, flags: set[str]) -> CpuFeatures:
        """The features of a CPU with these ``/proc/cpuinfo`` flags."""
        units = bool(flags & {"avx512_bf16", "amx_bf16"})
        onednn = {"avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
        return cls(bf16_units=units, onednn_bf16=onednn or units)

    @classmethod
    def from_torch(cls) -> CpuFeatures:
        """The features as torch reports them (for systems without ``/proc/cpuinfo``)."""
        probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        units = any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)
        # ATen's AVX512 level requires AVX512F, BW, VL and DQ.
        onednn = torch.backends.cpu.get_cpu_capability() == "AVX512"
        return cls(bf16_units=units, onednn_bf16=onednn or units)


def _cpuinfo_flags(path: Path = _CPUINFO) -> set[str] | None:
    """The flags of the first processor in ``path``, or None where it cannot be read."""
    try:
        text = path.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return set(value.split())
    return None


@functools.cache
def cpu_features() -> CpuFeatures:
    """This machine's :class:`CpuFeatures` (read once)."""
    flags = _cpuinfo_flags()
    return CpuFeatures.from_torch() if flags is None else CpuFeatures.from_flags(flags)


def bfloat16_warning(key: str, path: Bfloat16Path) -> str | None:
    """The one warning for ``key=bfloat16`` run the ``path`` way, or None where it is fast."""
    if path is Bfloat16Path.native:
        return None
    if path is Bfloat16Path.emulated:
        return (
            f"{key}=bfloat16 on a CPU without bfloat16 units (AVX512-BF16, AMX): oneDNN "
            f"emulates it, slower than float32 ({key}=float32 is faster here)"
        )
    return (
        f"{key}=bfloat16 on a CPU without bfloat16 units (AVX512-BF16, AMX) and without "
        "oneDNN's bfloat16 kernels (AVX512BW/VL/DQ or AVX-NE-CONVERT): the convolutions run as "
        f"plain PyTorch bfloat16 convolutions, several times slower than float32 ({key}=float32 "
        "is faster here)"
    )


def torso_dtype(precision: Precision, key: str, features: CpuFeatures | None = None) -> torch.dtype:
    """The dtype of a precision, warning once where bfloat16 is slow on this CPU.

    Args:
        precision: float32 or bfloat16.
        key: the config key, for the messages (``learner.precision``).
        features: the CPU; this machine's (:func:`cpu_features`) if None.
    """
    if precision == Precision.bfloat16:
        message = bfloat16_warning(key, (features or cpu_features()).bfloat16_path)
        if message is not None:
            warnings.warn(message, RuntimeWarning, stacklevel=3)
    return PRECISIONS[precision]
