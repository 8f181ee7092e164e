"""Policy checkpoints: one ``.pt`` file holds a network, its optimizer and how it was made.

A checkpoint is a ``torch.save`` dict (readable with ``weights_only=True``)::

    {"format": "primal2.checkpoint", "format_version": 1,
     "net": state_dict, "optimizer": state_dict | None, "episode": int,
     "config": {...the full config, with complete "observation" and "policy" sections...},
     "extra": {...}}

The ``observation`` section (channels, fov, n_pred, ...) and the ``policy`` widths
(``conv_channels``, ``hidden``, ``goal_fc``) fix the network's shape; :func:`load_checkpoint`
checks them against the requested ones and raises a :class:`CheckpointError` that names the file
and the first key that differs; an entry of the wrong type, a damaged archive (its CRCs are
checked) or a file that is not a checkpoint at all gives one too. Files are written to a
temporary file beside the target and renamed, so a crash never leaves half a checkpoint under
the real name.
"""

from __future__ import annotations

import numbers
import os
import pickle
import re
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from primal2.env.config import ObservationConfig
from primal2.errors import CheckpointError, ConfigError
from primal2.plain import from_plain, plain
from primal2.policy.config import PolicyConfig
from primal2.policy.net import NetSpec, Primal2Net

FORMAT = "primal2.checkpoint"
FORMAT_VERSION = 1
#: The policy keys that fix the network's shape (``name`` does not).
WIDTH_KEYS = ("conv_channels", "hidden", "goal_fc")
_KEYS = ("net", "optimizer", "episode", "config", "extra")


def _complete(schema: type, data: Any) -> dict:
    """``data`` (a config dataclass or plain data) over the schema's defaults, as plain data:
    every key present, types and values checked."""
    return plain(from_plain(schema, plain(data)))


@dataclass
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        path: the file it came from.
        net_state: the network's ``state_dict``.
        optimizer_state: the optimizer's ``state_dict`` (None if not saved).
        episode: training episodes done when it was saved.
        config: the full config it was trained with (plain dict).
        extra: whatever the trainer added (metrics, ...).
    """

    path: Path
    net_state: dict
    optimizer_state: dict | None
    episode: int
    config: dict
    extra: dict = field(default_factory=dict)

    @property
    def observation(self) -> dict:
        """The complete ``observation`` section, as plain data."""
        return self.config["observation"]

    @property
    def policy(self) -> dict:
        """The complete ``policy`` section, as plain data."""
        return self.config["policy"]

    @property
    def observation_config(self) -> ObservationConfig:
        """The observation the network was trained on."""
        return from_plain(ObservationConfig, self.observation)

    @property
    def policy_config(self) -> PolicyConfig:
        """The network's widths."""
        return from_plain(PolicyConfig, self.policy)

    @property
    def spec(self) -> NetSpec:
        return NetSpec.from_config(self.policy_config, self.observation_config)

    def build_net(self) -> Primal2Net:
        """The network with the saved weights (in eval mode)."""
        try:
            net = Primal2Net(self.spec)
        except ConfigError as e:
            raise CheckpointError(
                f"{self.path}: impossible network in the checkpoint ({e})"
            ) from None
        try:
            net.load_state_dict(self.net_state)
        except (RuntimeError, KeyError) as e:
            first = str(e).strip().splitlines()[0]
            raise CheckpointError(
                f"{self.path}: the saved weights do not fit the saved policy widths ({first})"
            ) from None
        return net.eval()

    def restore_optimizer(self, optimizer: torch.optim.Optimizer) -> None:
        """Load the saved optimizer state into ``optimizer`` (built on :meth:`build_net`'s
        parameters)."""
        if self.optimizer_state is None:
            raise CheckpointError(f"{self.path}: the checkpoint holds no optimizer state")
        try:
            optimizer.load_state_dict(self.optimizer_state)
        except (ValueError, KeyError) as e:
            raise CheckpointError(f"{self.path}: optimizer state does not fit ({e})") from None

    def check(
        self, observation: ObservationConfig | None = None, policy: PolicyConfig | None = None
    ) -> None:
        """Raise a :class:`CheckpointError` naming the first key where the checkpoint's
        observation config (every key) or policy widths differ from the requested ones."""
        if observation is not None:
            want = _complete(ObservationConfig, observation)
            for key, have in self.observation.items():
                if want.get(key) != have:
                    raise CheckpointError(
                        f"{self.path}: observation.{key} is {have!r} in the checkpoint but "
                        f"{want.get(key)!r} was requested (pass observation options that match "
                        f"the checkpoint)"
                    )
        if policy is not None:
            want = _complete(PolicyConfig, policy)
            for key in WIDTH_KEYS:
                if want[key] != self.policy[key]:
                    raise CheckpointError(
                        f"{self.path}: policy.{key} is {self.policy[key]!r} in the checkpoint but "
                        f"{want[key]!r} was requested"
                    )


def save_checkpoint(
    path: str | os.PathLike,
    net: Primal2Net,
    optimizer: torch.optim.Optimizer | None,
    episode: int,
    cfg_dict: object,
    extra: dict | None = None,
) -> Path:
    """Write a checkpoint atomically (temporary file, fsync, rename).

    Args:
        path: the ``.pt`` file (its folder is created).
        net: the network.
        optimizer: its optimizer, or None.
        episode: training episodes done.
        cfg_dict: the full config (a config dataclass, or plain data) with ``observation`` and
            ``policy`` sections that describe ``net``; missing keys take the schema defaults.
        extra: plain data to keep beside (numbers, strings, lists, dicts).

    Returns:
        The path written.

    Raises:
        ValueError: ``cfg_dict`` does not describe ``net``.
    """
    path = Path(path)
    config = plain(cfg_dict)
    config["observation"] = _complete(ObservationConfig, config.get("observation"))
    config["policy"] = _complete(PolicyConfig, config.get("policy"))
    described = NetSpec.from_config(
        from_plain(PolicyConfig, config["policy"]),
        from_plain(ObservationConfig, config["observation"]),
    )
    if described != net.spec:
        raise ValueError(f"the config describes {described}, but the network is {net.spec}")
    data = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "net": net.state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "episode": int(episode),
        "config": config,
        "extra": dict(extra or {}),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(data, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


#: torch.save's archives are zip files.
_ZIP_MAGIC = b"PK\x03\x04"


def _read(path: Path) -> Any:
    """``torch.load`` (tensors and plain data only), with one-line errors that tell a damaged
    checkpoint from a file that is not one (without torch's advice to load it unsafely)."""
    with open(path, "rb") as f:
        head = f.read(len(_ZIP_MAGIC))
    if head != _ZIP_MAGIC:
        what = "an empty file" if not head else "not a torch.save zip archive"
        raise CheckpointError(f"{path}: not a primal2 checkpoint ({what})")
    # A whole zip without torch's data.pkl is another kind of archive; a zip cut short (no
    # central directory) is left to torch, which names what is missing. torch.load does not
    # check the CRCs, so damaged weights would load silently.
    if zipfile.is_zipfile(path):
        try:
            with zipfile.ZipFile(path) as z:
                names, damaged = z.namelist(), z.testzip()
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError):
            names, damaged = None, None
        if names is not None and not any(n.endswith("data.pkl") for n in names):
            raise CheckpointError(
                f"{path}: not a primal2 checkpoint (a zip archive, but not one written by "
                "torch.save)"
            )
        if damaged is not None:
            raise CheckpointError(
                f"{path}: not a readable checkpoint (damaged: {damaged} fails its CRC check)"
            )
    try:
        with warnings.catch_warnings():
            # torch warns about the pickle protocol of files it did not write.
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(e))
        if found:
            raise CheckpointError(
                f"{path}: not a primal2 checkpoint (it holds a {found.group(1)} object; "
                "a primal2 checkpoint holds only tensors and plain data)"
            ) from None
        raise CheckpointError(f"{path}: not a readable checkpoint (damaged pickle data)") from None
    except Exception as e:  # torch raises many kinds on a damaged file
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(e).__name__}: {first})"
        ) from None


def _whole(value: Any) -> bool:
    """Whether ``value`` is an integer (not a bool)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _kind(value: Any) -> str:
    """A short description of a bad entry: its type and (shortened) value."""
    if value is None:
        return "None"
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def _check_entries(path: Path, data: dict) -> None:
    """Raise :class:`CheckpointError` naming the first entry of a loaded checkpoint dict that
    does not have the type :func:`save_checkpoint` writes."""

    def bad(key: str, value: Any, want: str) -> CheckpointError:
        return CheckpointError(f"{path}: the checkpoint's {key!r} entry is {_kind(value)}, {want}")

    net = data["net"]
    if not isinstance(net, dict):
        raise bad("net", net, "not the network's state_dict (a dict of tensors)")
    for name, value in net.items():
        if not isinstance(name, str) or not isinstance(value, torch.Tensor):
            raise bad(f"net.{name}", value, "not a tensor")
    opt = data["optimizer"]
    if opt is not None and not (
        isinstance(opt, dict)
        and isinstance(opt.get("state"), dict)
        and isinstance(opt.get("param_groups"), list)
    ):
        raise bad("optimizer", opt, "neither None nor an optimizer's state_dict")
    episode = data["episode"]
    if not _whole(episode) or episode < 0:
        raise bad("episode", episode, "not a whole number of episodes >= 0")
    config = data["config"]
    if not isinstance(config, dict):
        raise bad("config", config, "not a dict")
    for key in ("observation", "policy"):
        if not isinstance(config[key], dict):
            raise bad(f"config.{key}", config[key], "not a dict")
    if data["extra"] is not None and not isinstance(data["extra"], dict):
        raise bad("extra", data["extra"], "not a dict")


def load_checkpoint(
    path: str | os.PathLike,
    observation: ObservationConfig | None = None,
    policy: PolicyConfig | None = None,
) -> Checkpoint:
    """Read a checkpoint, and check it against the requested configs.

    Args:
        path: the ``.pt`` file.
        observation: the requested observation config; None skips the check.
        policy: the requested policy config (its widths are checked); None skips it.

    Returns:
        :class:`Checkpoint` (on the CPU).

    Raises:
        CheckpointError: missing, unreadable, foreign or mismatched file; the message names the
            file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    data = _read(path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a primal2 checkpoint (no 'format: {FORMAT}' entry)")
    version = data.get("format_version")
    if not _whole(version) or not 1 <= version <= FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format_version {version!r} is not supported (at most "
            f"{FORMAT_VERSION})"
        )
    missing = [k for k in _KEYS if k not in data]
    config = data.get("config")
    if not missing and isinstance(config, dict):
        missing = [f"config.{k}" for k in ("observation", "policy") if k not in config]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks the entry {missing[0]!r}")
    _check_entries(path, data)
    for key, schema in (("observation", ObservationConfig), ("policy", PolicyConfig)):
        try:
            config[key] = _complete(schema, config[key])
        except Exception as e:  # OmegaConf's errors: unknown keys, wrong types
            first = (str(e).strip().splitlines() or [""])[0][:200]
            raise CheckpointError(f"{path}: malformed config.{key} entry ({first})") from None
    ckpt = Checkpoint(
        path=path,
        net_state=data["net"],
        optimizer_state=data["optimizer"],
        episode=int(data["episode"]),
        config=config,
        extra=data["extra"] or {},
    )
    ckpt.check(observation, policy)
    return ckpt


def strip_checkpoint(
    src: str | os.PathLike, dst: str | os.PathLike, extra: dict | None = None
) -> Path:
    """Write ``src`` without its optimizer state to ``dst`` (about a third of the size): what a
    shipped model needs to run. ``extra`` is merged into the saved extras (e.g. provenance).

    Raises:
        CheckpointError: ``src`` is not a readable checkpoint.
    """
    ckpt = load_checkpoint(src)
    return save_checkpoint(
        dst,
        ckpt.build_net(),
        None,
        ckpt.episode,
        ckpt.config,
        {**ckpt.extra, **(extra or {})},
    )
