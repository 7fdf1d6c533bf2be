"""The dataset interface: :class:`TransitionData`, the rollout dataset of the RL prior as :func:`train` reads
it (o, a^(0), mu_RL, sigma_RL of Alg. 1 lines 5-6, and r, o', done for the offline-RL methods), with its
checks and minibatches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from drip_lite.diffusion.config import ACTION_DIM
from drip_lite.nets import obs_to_tensor

OBS_KEYS = ("bev", "lidar", "target")


@dataclass
class TransitionData:
    """The rollout dataset as :func:`train` reads it: N successful-episode steps of the RL prior (Sec. IV-A).

    - ``obs``: dict of ``bev`` (N, H, W) uint8 0/1, ``lidar`` (N, 36) float32 [m], ``target`` (N, 6)
      float32 (the env's observation, batched);
    - ``action`` (N, 2): the executed action a^(0), normalised to [-1, 1]^2;
    - ``mu_rl``, ``sigma_rl`` (N, 2): the prior's moments at o in the same space;
    - ``reward`` (N,), ``next_obs`` (like ``obs``), ``done`` (N,) (1 where the episode ended at this step):
      needed by the offline-RL methods only;
    - ``next_mu_rl``, ``next_sigma_rl`` (N, 2): the prior at o' (optional; DRIP-RL's TD target computes
      them with the SAC prior when absent);
    - ``from_expansion`` (N,): carried, not used by training;
    - ``success`` (N,) bool: whether the episode of each pair parked (a *marked* rollout file, collected
      with ``keep_failures=True``); None = every pair is from a successful episode (the paper's dataset,
      Sec. IV-A: "other trajectories are discarded"). The imitation methods refuse a dataset with failures
      (:func:`~drip_lite.diffusion.train`); the critic methods learn Q from every pair and the actor's
      imitation term from the successful ones only.

    :meth:`from_arrays` builds it from flat arrays (an ``np.load`` of an .npz with keys ``bev``, ``lidar``,
    ``target``, ``action``, ``mu_rl``, ``sigma_rl``, ``reward``, ``next_bev``, ``next_lidar``,
    ``next_target``, ``done`` and optionally ``next_mu_rl``, ``next_sigma_rl``, ``from_expansion``,
    ``success``).
    """

    obs: dict[str, np.ndarray]
    action: np.ndarray
    mu_rl: np.ndarray
    sigma_rl: np.ndarray
    reward: np.ndarray | None = None
    next_obs: dict[str, np.ndarray] | None = None
    done: np.ndarray | None = None
    next_mu_rl: np.ndarray | None = None
    next_sigma_rl: np.ndarray | None = None
    from_expansion: np.ndarray | None = None
    success: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.action)
        if n == 0:
            raise ValueError("the dataset is empty; expected at least one (o, a) pair")
        self.obs = _check_obs(self.obs, n, "obs")
        self.action = _check_array(self.action, (n, ACTION_DIM), "action")
        if np.abs(self.action).max() > 1.0 + 1e-6:
            raise ValueError(
                f"action holds values up to {np.abs(self.action).max():.3g} in magnitude; expected "
                "normalised actions in [-1, 1]^2"
            )
        self.mu_rl = _check_array(self.mu_rl, (n, ACTION_DIM), "mu_rl")
        self.sigma_rl = _check_array(self.sigma_rl, (n, ACTION_DIM), "sigma_rl")
        if not np.all(self.sigma_rl > 0):
            raise ValueError("sigma_rl must be positive everywhere (the prior's std in the normalised space)")
        if self.reward is not None:
            self.reward = _check_array(self.reward, (n,), "reward")
        if self.done is not None:
            self.done = _check_array(self.done, (n,), "done")
        if self.next_obs is not None:
            self.next_obs = _check_obs(self.next_obs, n, "next_obs")
        for name in ("next_mu_rl", "next_sigma_rl"):
            if getattr(self, name) is not None:
                setattr(self, name, _check_array(getattr(self, name), (n, ACTION_DIM), name))
        if (self.next_mu_rl is None) != (self.next_sigma_rl is None):
            raise ValueError("next_mu_rl and next_sigma_rl come together; got only one of them")
        if self.success is not None:
            flag = np.asarray(self.success)
            if flag.shape != (n,) or not np.isin(flag, (0, 1)).all():
                raise ValueError(
                    f"dataset field 'success' has shape {flag.shape} or values other than 0 / 1; expected "
                    f"({n},) episode-success flags"
                )
            self.success = flag.astype(bool)

    @property
    def failed_pairs(self) -> int:
        """How many pairs come from episodes that did not park (0 for an unmarked dataset)."""
        return 0 if self.success is None else int((~self.success).sum())

    def only_successes(self) -> TransitionData:
        """The pairs of the successful episodes (what the imitation methods may train on)."""
        if self.failed_pairs == 0:
            return self
        keep = np.flatnonzero(self.success)

        def sub(x):
            if x is None:
                return None
            return {k: v[keep] for k, v in x.items()} if isinstance(x, dict) else x[keep]

        return TransitionData(**{f: sub(getattr(self, f)) for f in self.__dataclass_fields__})

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> TransitionData:
        """From flat arrays (class docstring); keys beyond those named are ignored."""
        need = [*OBS_KEYS, "action", "mu_rl", "sigma_rl"]
        missing = [k for k in need if k not in arrays]
        if missing:
            raise ValueError(f"dataset arrays lack {missing}; expected at least {need}")
        has_next = all(f"next_{k}" in arrays for k in OBS_KEYS)

        def get(k):
            return np.asarray(arrays[k]) if k in arrays else None

        return cls(
            obs={k: np.asarray(arrays[k]) for k in OBS_KEYS},
            action=get("action"),
            mu_rl=get("mu_rl"),
            sigma_rl=get("sigma_rl"),
            reward=get("reward"),
            next_obs={k: np.asarray(arrays[f"next_{k}"]) for k in OBS_KEYS} if has_next else None,
            done=get("done"),
            next_mu_rl=get("next_mu_rl"),
            next_sigma_rl=get("next_sigma_rl"),
            from_expansion=get("from_expansion"),
            success=get("success"),
        )

    def __len__(self) -> int:
        return len(self.action)

    @classmethod
    def concatenate(cls, parts: Sequence[TransitionData]) -> TransitionData:
        """The pairs of ``parts`` one after another (a part given twice counts twice: how a smaller, better
        dataset is weighted up in a mix, since batches are drawn uniformly over pairs). Every part must
        carry the same optional fields; ``success`` may be missing from some (their pairs all parked)."""
        if not parts:
            raise ValueError("nothing to concatenate; expected at least one dataset")
        fields = [f for f in cls.__dataclass_fields__ if f != "success"]
        for f in fields:
            have = {getattr(p, f) is not None for p in parts}
            if len(have) > 1:
                raise ValueError(f"the datasets disagree on {f!r}: some carry it, some do not")

        def cat(values):
            if values[0] is None:
                return None
            if isinstance(values[0], dict):
                return {k: np.concatenate([v[k] for v in values]) for k in values[0]}
            return np.concatenate(values)

        out = {f: cat([getattr(p, f) for p in parts]) for f in fields}
        if any(p.success is not None for p in parts):
            flags = [p.success if p.success is not None else np.ones(len(p), bool) for p in parts]
            out["success"] = np.concatenate(flags)
        return cls(**out)

    @property
    def has_transitions(self) -> bool:
        """Whether reward, next_obs and done are there (the offline-RL methods need them)."""
        return self.reward is not None and self.next_obs is not None and self.done is not None

    def batch(self, idx: np.ndarray, device: str | torch.device = "cpu") -> dict[str, Any]:
        """Rows ``idx`` as float32 tensors on ``device``: obs, action, mu_rl, sigma_rl (+ the RL entries)."""

        def t(x):
            return torch.as_tensor(x[idx], dtype=torch.float32, device=device)

        b: dict[str, Any] = {
            "obs": obs_to_tensor({k: v[idx] for k, v in self.obs.items()}, device),
            "action": t(self.action),
            "mu_rl": t(self.mu_rl),
            "sigma_rl": t(self.sigma_rl),
        }
        if self.has_transitions:
            b["reward"], b["done"] = t(self.reward), t(self.done)
            b["next_obs"] = obs_to_tensor({k: v[idx] for k, v in self.next_obs.items()}, device)
        if self.next_mu_rl is not None:
            b["next_mu_rl"], b["next_sigma_rl"] = t(self.next_mu_rl), t(self.next_sigma_rl)
        if self.failed_pairs:
            b["success"] = t(self.success)  # 1 / 0: the mask of the actor's imitation term
        return b


def _check_array(x: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != shape:
        raise ValueError(f"dataset field {name!r} has shape {a.shape}; expected {shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"dataset field {name!r} holds NaN or infinity; expected finite numbers")
    return a


def _check_obs(obs: Mapping[str, np.ndarray], n: int, name: str) -> dict[str, np.ndarray]:
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ValueError(f"dataset field {name!r} lacks {missing}; expected the keys {list(OBS_KEYS)}")
    out = {}
    for k in OBS_KEYS:
        a = np.asarray(obs[k])
        if a.ndim < 2 or a.shape[0] != n:
            raise ValueError(f"dataset field {name}[{k!r}] has shape {a.shape}; expected ({n}, ...)")
        out[k] = a
    return out
