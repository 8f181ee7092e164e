"""Damaged and foreign checkpoint files: one line naming the file and the entry at fault."""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from primal2.env.config import ObservationConfig
from primal2.errors import CheckpointError
from primal2.policy.checkpoint import load_checkpoint, save_checkpoint
from primal2.policy.config import PolicyConfig
from primal2.policy.net import make_net

ROOT = Path(__file__).resolve().parents[1]
SMALL = PolicyConfig(name="small", conv_channels=4, hidden=16, goal_fc=4)


@pytest.fixture
def good(tmp_path) -> Path:
    torch.manual_seed(0)
    net = make_net(SMALL, ObservationConfig())
    cfg = {"observation": ObservationConfig(), "policy": SMALL}
    return save_checkpoint(tmp_path / "good.pt", net, None, 3, cfg, {"valid_rate": 0.5})


def damaged(good: Path, change: Callable[[dict], None]) -> Path:
    """A copy of ``good`` (beside it, as ``bad.pt``) with ``change`` applied to its dict."""
    data = torch.load(good, weights_only=True)
    change(data)
    path = good.with_name("bad.pt")
    torch.save(data, path)
    return path


def put(*keys: str, value) -> Callable[[dict], None]:
    def change(data: dict) -> None:
        node = data
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return change


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (put("net", value=[1, 2]), r"'net' entry is list \[1, 2\], not the network's state_dict"),
        (put("net", value=None), r"'net' entry is None, not the network's state_dict"),
        (put("net", "fc1.weight", value=3), r"'net\.fc1\.weight' entry is int 3, not a tensor"),
        (put("episode", value="abc"), r"'episode' entry is str 'abc', not a whole number"),
        (put("episode", value=None), r"'episode' entry is None, not a whole number"),
        (put("episode", value=1.5), r"'episode' entry is float 1\.5, not a whole number"),
        (put("episode", value=-3), r"'episode' entry is int -3, not a whole number"),
        (put("optimizer", value=[1]), r"'optimizer' entry is list \[1\], neither None nor"),
        (put("config", value=[1]), r"'config' entry is list \[1\], not a dict"),
        (put("config", "policy", value=None), r"'config\.policy' entry is None, not a dict"),
        (
            put("config", "observation", value={"nope": 1}),
            r"malformed config\.observation entry \(Key 'nope' not in 'ObservationConfig'\)$",
        ),
        (
            put("config", "policy", value={"hidden": "wide"}),
            r"malformed config\.policy entry \(Value 'wide' of type 'str' could not be converted",
        ),
        (put("extra", value="x"), r"'extra' entry is str 'x', not a dict"),
        (put("format_version", value=0), r"checkpoint format_version 0 is not supported"),
        (lambda d: d.pop("episode"), r"checkpoint lacks the entry 'episode'"),
    ],
    ids=[
        "net-list",
        "net-none",
        "net-int-weight",
        "episode-str",
        "episode-none",
        "episode-float",
        "episode-negative",
        "optimizer-list",
        "config-list",
        "policy-none",
        "observation-unknown-key",
        "policy-bad-width",
        "extra-str",
        "version-0",
        "no-episode",
    ],
)
def test_a_damaged_entry_is_named(good, change, message):
    bad = damaged(good, change)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(bad)
    text = str(info.value)
    assert text.startswith(f"{bad}: ") and "\n" not in text
    assert re.search(message, text), text


def not_checkpoints(folder: Path) -> dict[str, Path]:
    """Files that are not primal2 checkpoints at all, by kind."""
    files = {}

    def add(name: str, data: bytes) -> None:
        files[name] = folder / f"{name}.pt"
        files[name].write_bytes(data)

    add("random", os.urandom(4000))
    add("text", b"hello world\n" * 10)
    add("empty", b"")
    add("pickle", pickle.dumps({"format": "primal2.checkpoint", "net": {}}))
    files["zip"] = folder / "zip.pt"
    with zipfile.ZipFile(files["zip"], "w") as z:
        z.writestr("notes/a.txt", "not a tensor")
    files["object"] = folder / "object.pt"
    torch.save({"format": "primal2.checkpoint", "where": Path("x")}, files["object"])
    return files


@pytest.mark.parametrize(
    ("kind", "why"),
    [
        ("random", r"not a torch\.save zip archive"),
        ("text", r"not a torch\.save zip archive"),
        ("empty", r"an empty file"),
        ("pickle", r"not a torch\.save zip archive"),
        ("zip", r"a zip archive, but not one written by torch\.save"),
        ("object", r"it holds a pathlib\.\w*Path object; a primal2 checkpoint holds only tensors"),
    ],
)
def test_a_file_that_is_not_a_checkpoint_says_so(tmp_path, kind, why):
    path = not_checkpoints(tmp_path)[kind]
    with pytest.raises(
        CheckpointError, match=rf"{kind}\.pt: not a primal2 checkpoint \({why}"
    ) as e:
        load_checkpoint(path)
    assert "weights_only" not in str(e.value) and "\n" not in str(e.value)


def test_damaged_weights_fail_their_crc_check(good):
    data = bytearray(good.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = bytes(b ^ 0xFF for b in data[middle : middle + 16])
    bad = good.with_name("flipped.pt")
    bad.write_bytes(bytes(data))
    with pytest.raises(
        CheckpointError, match=r"flipped\.pt: not a readable checkpoint \(damaged: "
    ):
        load_checkpoint(bad)


@pytest.mark.slow
def test_cli_reports_a_damaged_checkpoint_on_one_line(good, tmp_path):
    bad = damaged(good, put("episode", value="abc"))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "primal2",
            "task=rollout",
            "planner=primal2",
            f"planner.checkpoint={bad}",
            "env.max_steps=2",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"error: {bad}: the checkpoint's 'episode' entry is str 'abc', not a whole number of "
        "episodes >= 0"
    ]
