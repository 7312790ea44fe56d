"""The actor of SAC and TQC (the same MLP -> tanh-squashed Gaussian) evaluated with numpy alone.

Dataset builds sample actions from the behaviour policy's distribution, as D4RL did. Running the
actor in numpy, batched over many environments, avoids torch's per-call overhead (a 256x256 MLP on one
observation costs far more in dispatch than in arithmetic) and keeps the builds free of torch and
stable-baselines3. The weights come from stable-baselines3's SAC or sb3-contrib's TQC actor
(``drwkv.experts.sb3.actor_from_sb3``).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# stable-baselines3 clamps the log standard deviation to this range before sampling.
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


@dataclass(frozen=True)
class SquashedGaussianActor:
    hidden: tuple[tuple[np.ndarray, np.ndarray], ...]  # ((W (out, in), b (out,)), ...) each followed by ReLU
    mean: tuple[np.ndarray, np.ndarray]
    log_std: tuple[np.ndarray, np.ndarray]
    action_low: np.ndarray
    action_high: np.ndarray

    def __post_init__(self) -> None:
        # float64 copies made once: mixing float32 weights into float64 products would cast every call.
        layers = [*self.hidden, self.mean, self.log_std]
        object.__setattr__(self, "_layers64", [(w.astype(np.float64).T.copy(), b.astype(np.float64))
                                               for w, b in layers])

    @property
    def obs_dim(self) -> int:
        return int(self.hidden[0][0].shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.mean[0].shape[0])

    def distribution(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pre-tanh Gaussian mean and standard deviation for a batch of observations (B, obs_dim).

        Computed in float64: BLAS sums float32 products in a batch-size dependent order, and the
        last-bit differences would make a build depend on how many environments ran side by side.
        """
        x = np.asarray(observations, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"actor: observations must be (B, {self.obs_dim}), got {x.shape}")
        *hidden, (mean_w, mean_b), (std_w, std_b) = self._layers64
        for weight_t, bias in hidden:
            x = np.maximum(x @ weight_t + bias, 0.0)
        mean = x @ mean_w + mean_b
        log_std = np.clip(x @ std_w + std_b, LOG_STD_MIN, LOG_STD_MAX)
        return mean, np.exp(log_std)

    def act(self, observations: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Actions for a batch: sampled from the policy with ``rng``, its mode (tanh of the mean) without."""
        mean, std = self.distribution(observations)
        if rng is None:
            squashed = np.tanh(mean)
        else:
            noise = rng.standard_normal(mean.shape, dtype=np.float32)
            squashed = np.tanh(mean + std * noise)
        return self.scale(squashed)

    def scale(self, squashed: np.ndarray) -> np.ndarray:
        """SAC acts in [-1, 1]; map onto the environment's box as stable-baselines3's predict() does."""
        return (self.action_low + 0.5 * (squashed + 1.0) * (self.action_high - self.action_low)).astype(np.float32)

    # --- files ---------------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        arrays = {"action_low": self.action_low, "action_high": self.action_high,
                  "mean_weight": self.mean[0], "mean_bias": self.mean[1],
                  "log_std_weight": self.log_std[0], "log_std_bias": self.log_std[1]}
        for index, (weight, bias) in enumerate(self.hidden):
            arrays[f"hidden{index}_weight"] = weight
            arrays[f"hidden{index}_bias"] = bias
        return arrays

    def fingerprint(self) -> str:
        """sha256 of the weights (not of the .npz bytes, which carry zip timestamps)."""
        digest = hashlib.sha256()
        for key, value in sorted(self.arrays().items()):
            digest.update(key.encode())
            digest.update(np.ascontiguousarray(value, dtype=np.float32).tobytes())
        return digest.hexdigest()

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as file:
            np.savez_compressed(file, **self.arrays())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SquashedGaussianActor":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"actor file {str(path)!r} does not exist")
        with np.load(path) as data:
            arrays = {key: data[key] for key in data.files}
        return cls.from_arrays(arrays, f"actor file {str(path)!r}")

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], source: str = "actor") -> "SquashedGaussianActor":
        """The actor of ``arrays()``'s layout (``source`` names where they came from in errors)."""
        arrays = {key: np.asarray(value).astype(np.float32) for key, value in arrays.items()}
        layers = sorted(int(key[len("hidden"):-len("_weight")]) for key in arrays
                        if key.startswith("hidden") and key.endswith("_weight"))
        required = {"action_low", "action_high", "mean_weight", "mean_bias", "log_std_weight", "log_std_bias"}
        if missing := required - arrays.keys():
            raise ValueError(f"{source} lacks {sorted(missing)}")
        if layers != list(range(len(layers))) or not layers:
            raise ValueError(f"{source} has hidden layers {layers}, expected 0..n-1")
        return cls(
            hidden=tuple((arrays[f"hidden{i}_weight"], arrays[f"hidden{i}_bias"]) for i in layers),
            mean=(arrays["mean_weight"], arrays["mean_bias"]),
            log_std=(arrays["log_std_weight"], arrays["log_std_bias"]),
            action_low=arrays["action_low"],
            action_high=arrays["action_high"],
        )
