"""Run an exported policy (policy.npz) with NumPy alone: no JAX import.

The file holds the actor's dense layers (hidden_<i>_kernel/bias, out_kernel/bias), the
observation normaliser (obs_mean, obs_var, normalize_obs) and the config as a JSON string.
It is read with allow_pickle=False.
"""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np

FORMAT_VERSION = 1


class PolicyFileError(ValueError):
    """policy.npz is missing, malformed or of another format."""


def check_layers(path, policy: "NumpyPolicy") -> None:
    """Shapes that chain, a normaliser of the input's size, finite numbers: a PolicyFileError
    naming the first problem, at load time rather than at the first call."""
    for i, (kernel, bias) in enumerate(policy.layers):
        if kernel.ndim != 2 or bias.shape != (kernel.shape[1],):
            raise PolicyFileError(f"{path}: layer {i} has kernel {kernel.shape} and bias {bias.shape}; "
                                  "expected (inputs, outputs) and (outputs,)")
        if i and policy.layers[i - 1][0].shape[1] != kernel.shape[0]:
            raise PolicyFileError(f"{path}: layer shapes {policy.layers[i - 1][0].shape} and "
                                  f"{kernel.shape} do not chain")
    n_in = policy.layers[0][0].shape[0]
    for name in ("obs_mean", "obs_var"):
        v = getattr(policy, name)
        if v.shape != (n_in,):
            raise PolicyFileError(f"{path}: {name} has shape {v.shape}, the first layer takes {n_in} inputs")
    if np.any(policy.obs_var < 0):
        raise PolicyFileError(f"{path}: obs_var has negative entries")
    arrays = [a for layer in policy.layers for a in layer] + [policy.obs_mean, policy.obs_var]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise PolicyFileError(f"{path}: the policy holds non-finite weights (NaN or inf): its "
                              "training diverged; export an earlier checkpoint")


class NumpyPolicy:
    """Deterministic actor: action = tanh(MLP(normalise(obs))), in [-1, 1]^6."""

    def __init__(self, layers, obs_mean, obs_var, normalize_obs: bool, config: dict,
                 log_std=None):
        self.layers = layers  # list of (kernel, bias); tanh between them
        self.obs_mean = obs_mean
        self.obs_var = obs_var
        self.obs_std = np.sqrt(obs_var + 1e-8)
        self.normalize_obs = bool(normalize_obs)
        self.config = config
        self.log_std = log_std  # the training policy's noise, per action (pre-squash)
        self.observation_size = layers[0][0].shape[0]
        self.action_size = layers[-1][0].shape[1]

    @classmethod
    def load(cls, path: str | os.PathLike) -> "NumpyPolicy":
        if not os.path.isfile(path):
            raise PolicyFileError(f"policy file not found: {path}")
        try:
            loaded = np.load(path, allow_pickle=False)
            if isinstance(loaded, np.lib.npyio.NpzFile):
                with loaded as f:
                    data = {k: f[k] for k in f.files}
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
            raise PolicyFileError(f"{path} is not a valid policy.npz: {e}") from e
        if not isinstance(loaded, np.lib.npyio.NpzFile):  # a bare .npy array
            raise PolicyFileError(f"{path} is not a valid policy.npz: it holds a single array, "
                                  f"not an .npz archive")
        try:
            version = int(data["format_version"])
            if version != FORMAT_VERSION:
                raise PolicyFileError(f"{path}: format_version {version}, expected {FORMAT_VERSION}")
            n_hidden = int(data["num_hidden"])
            layers = [(data[f"hidden_{i}_kernel"].astype(np.float64),
                       data[f"hidden_{i}_bias"].astype(np.float64)) for i in range(n_hidden)]
            layers.append((data["out_kernel"].astype(np.float64), data["out_bias"].astype(np.float64)))
            config = json.loads(str(data["config_json"]))
            policy = cls(layers, data["obs_mean"].astype(np.float64),
                         data["obs_var"].astype(np.float64), bool(data["normalize_obs"]), config,
                         data["log_std"].astype(np.float64) if "log_std" in data else None)
        except KeyError as e:
            raise PolicyFileError(f"{path} lacks the entry {e.args[0]!r}") from e
        except json.JSONDecodeError as e:
            raise PolicyFileError(f"{path}: config_json is not valid JSON: {e}") from e
        check_layers(path, policy)
        return policy

    def __call__(self, obs) -> np.ndarray:
        return np.tanh(self.pre_squash(obs))

    def pre_squash(self, obs) -> np.ndarray:
        """The Gaussian's mean u before the action's tanh."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-1:] != (self.observation_size,):
            raise ValueError(f"observation must have last dimension {self.observation_size}, "
                             f"got shape {obs.shape}")
        x = obs
        if self.normalize_obs:
            x = np.clip((x - self.obs_mean) / self.obs_std, -10.0, 10.0)
        for kernel, bias in self.layers[:-1]:
            x = np.tanh(x @ kernel + bias)
        kernel, bias = self.layers[-1]
        return x @ kernel + bias

    def with_training_noise(self, scale: float, seed: int):
        """A stochastic copy: tanh(u + scale exp(log_std) N(0, 1)), the training policy's
        sampling at scale 1."""
        if self.log_std is None:
            raise ValueError("this policy file records no log_std to sample with")
        if (self.config.get("train_config") or {}).get("state_std"):
            raise ValueError("a state_std actor's noise depends on the observation, and its "
                             "export keeps the mean head alone: sample it from a checkpoint")
        rng = np.random.default_rng(seed)
        std = scale * np.exp(self.log_std)

        def act(obs):
            u = self.pre_squash(obs)
            return np.tanh(u + std * rng.standard_normal(u.shape))
        return act
