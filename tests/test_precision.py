"""bfloat16 on every CPU (primal2.policy.precision): the path is chosen from the CPU's features,
which the tests choose, so that no test depends on the CPU it runs on."""

from __future__ import annotations

import warnings

import pytest
import torch

import primal2.policy.net as net_module
from primal2.policy.config import Precision
from primal2.policy.net import InferenceNet, NetSpec, Primal2Net
from primal2.policy.precision import (
    Bfloat16Path,
    CpuFeatures,
    _cpuinfo_flags,
    bfloat16_warning,
    torso_dtype,
)

NATIVE = CpuFeatures(bf16_units=True, onednn_bf16=True)
EMULATED = CpuFeatures(bf16_units=False, onednn_bf16=True)
AVX2_ONLY = CpuFeatures(bf16_units=False, onednn_bf16=False)

AVX2_FLAGS = {"sse4_2", "avx", "avx2", "fma", "f16c"}
AVX512_FLAGS = AVX2_FLAGS | {"avx512f", "avx512bw", "avx512vl", "avx512dq"}


def batch(b: int = 17):
    g = torch.Generator().manual_seed(3)
    return torch.rand(b, 11, 11, 11, generator=g), torch.randn(b, 3, generator=g)


@pytest.mark.parametrize(
    ("flags", "path"),
    [
        (AVX2_FLAGS, Bfloat16Path.eager),
        (AVX2_FLAGS | {"avx_ne_convert"}, Bfloat16Path.emulated),
        (AVX512_FLAGS, Bfloat16Path.emulated),
        (AVX512_FLAGS | {"avx512_bf16"}, Bfloat16Path.native),
        (AVX512_FLAGS | {"amx_bf16", "amx_tile"}, Bfloat16Path.native),
        # one of the three AVX512 subsets missing: oneDNN has no bfloat16 kernels
        (AVX2_FLAGS | {"avx512f", "avx512bw", "avx512vl"}, Bfloat16Path.eager),
    ],
)
def test_the_path_follows_the_cpu_flags(flags, path):
    assert CpuFeatures.from_flags(flags).bfloat16_path is path


def test_cpuinfo_flags_are_read_from_the_first_processor(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu avx2 avx512bw\n\n"
        "processor\t: 1\nflags\t\t: fpu\n"
    )
    assert _cpuinfo_flags(info) == {"fpu", "avx2", "avx512bw"}
    assert _cpuinfo_flags(tmp_path / "absent") is None


def test_one_warning_names_what_runs_and_the_fast_choice():
    assert bfloat16_warning("planner.precision", Bfloat16Path.native) is None
    emulated = bfloat16_warning("planner.precision", Bfloat16Path.emulated)
    eager = bfloat16_warning("learner.precision", Bfloat16Path.eager)
    assert "emulates" in emulated and "planner.precision=float32 is faster" in emulated
    assert "plain PyTorch" in eager and "learner.precision=float32 is faster" in eager


@pytest.mark.parametrize(
    "features", [NATIVE, EMULATED, AVX2_ONLY], ids=lambda f: f.bfloat16_path.value
)
def test_training_precision_warns_only_where_bfloat16_is_slow(features):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert torso_dtype(Precision.bfloat16, "learner.precision", features) == torch.bfloat16
        assert torso_dtype(Precision.float32, "learner.precision", features) == torch.float32
    assert len(caught) == (features.bfloat16_path is not Bfloat16Path.native)


def test_a_cpu_without_onednn_bfloat16_runs_bfloat16_without_onednn():
    """Forced "no bfloat16 units, no oneDNN kernels" on any CPU: one warning, bfloat16 convolutions
    off oneDNN, logits close to float32's."""
    net = Primal2Net(NetSpec(in_channels=11))
    with pytest.warns(RuntimeWarning, match=r"planner\.precision=bfloat16 .* plain PyTorch") as w:
        fast = InferenceNet(net, precision=Precision.bfloat16, features=AVX2_ONLY)
    assert len(w) == 1
    assert (fast.precision, fast.mkldnn, fast.dtype) == (Precision.bfloat16, False, torch.bfloat16)
    maps, goal = batch()
    with torch.no_grad():
        a = net(maps, goal)
    b = fast(maps, goal)
    scale = float(a.logits.abs().max())
    torch.testing.assert_close(b.logits, a.logits, atol=0.03 * scale, rtol=0)
    assert float((b.logits - a.logits).abs().max()) > 1e-4 * scale  # bfloat16 really ran


def test_onednn_refusing_bfloat16_falls_back_with_one_warning(monkeypatch):
    """Forced "bfloat16 units" on a CPU where oneDNN then refuses to pack bfloat16 weights (the
    error an AVX2-only CPU gives): no crash, one warning, the eager path."""

    def refuse(torso, dtype):
        if dtype == torch.bfloat16:
            raise RuntimeError("mkldnn_reorder_conv2d_weight: bf16 path needs the cpu support")
        return real(torso, dtype)

    real = net_module.onednn_torso
    monkeypatch.setattr(net_module, "onednn_torso", refuse)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fast = InferenceNet(
            Primal2Net(NetSpec(in_channels=11)), precision=Precision.bfloat16, features=NATIVE
        )
    assert len(caught) == 1 and "plain PyTorch" in str(caught[0].message)
    assert (fast.precision, fast.mkldnn) == (Precision.bfloat16, False)
    maps, goal = batch()
    assert fast(maps, goal).logits.shape == (17, 5)


def test_bfloat16_units_take_onednn_without_a_warning(monkeypatch):
    """Forced "bfloat16 units" on any CPU: oneDNN is asked for bfloat16 weights, and nothing
    warns (packing is recorded, not run, so that the test does not depend on the CPU)."""
    asked = []

    def pack(torso, dtype):
        asked.append(dtype)
        return torso.to(dtype=dtype)

    monkeypatch.setattr(net_module, "onednn_torso", pack)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fast = InferenceNet(
            Primal2Net(NetSpec(in_channels=11)), precision=Precision.bfloat16, features=NATIVE
        )
    assert not caught
    assert asked == [torch.bfloat16]
    assert fast.mkldnn == torch.backends.mkldnn.is_available()


def test_float32_never_warns():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        InferenceNet(Primal2Net(NetSpec(in_channels=11)), features=AVX2_ONLY)
    assert not caught
