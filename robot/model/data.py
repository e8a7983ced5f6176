"""Feature tables (Parquet, :mod:`robot.data.schema` columns) → tensors, and normalisation stats."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pandas as pd
import torch

from robot.data import schema


@dataclasses.dataclass
class FeatureTensors:
    """One split as tensors. M samples, N segments."""

    s: torch.Tensor  # (M, N, 15) raw inputs
    dx_gt: torch.Tensor  # (M, N, 3) ΔX_GT local
    base: torch.Tensor  # (M, 3) GT node 0 pose at t (the FK layer's base)
    nodes1: torch.Tensor  # (M, N+1, 3) GT node poses at t+1
    weight: torch.Tensor  # (M,) per-sample balancing weight
    difficulty: np.ndarray  # (M,) str

    @property
    def n_segments(self) -> int:
        return int(self.s.shape[1])

    def __len__(self) -> int:
        return int(self.s.shape[0])

    def to(self, device: torch.device | str, dtype: torch.dtype | None = None) -> FeatureTensors:
        kw: dict[str, Any] = {"device": device}
        if dtype is not None:
            kw["dtype"] = dtype
        return dataclasses.replace(
            self, s=self.s.to(**kw), dx_gt=self.dx_gt.to(**kw), base=self.base.to(**kw),
            nodes1=self.nodes1.to(**kw), weight=self.weight.to(**kw),
        )

    def subset(self, idx: torch.Tensor | np.ndarray) -> FeatureTensors:
        ti = torch.as_tensor(idx, device=self.s.device)
        return FeatureTensors(self.s[ti], self.dx_gt[ti], self.base[ti], self.nodes1[ti], self.weight[ti],
                              self.difficulty[np.asarray(idx)])


def tensors_from_frame(df: pd.DataFrame, dtype: torch.dtype = torch.float32) -> FeatureTensors:
    """A feature table → :class:`FeatureTensors` (N from its columns)."""
    n = schema.n_segments_of(list(df.columns))
    m = len(df)

    def block(cols: list[str], shape: tuple[int, ...]) -> torch.Tensor:
        return torch.tensor(df[cols].to_numpy(np.float64, copy=True).reshape(shape), dtype=dtype)

    nodes_t = block(schema.global_columns(n, False), (m, n + 1, 3))
    weight = df["weight"].to_numpy(np.float64) if "weight" in df else np.ones(m)
    diff = df["difficulty"].astype(str).to_numpy() if "difficulty" in df else np.full(m, "unknown")
    return FeatureTensors(
        s=block(schema.input_columns(n), (m, n, schema.INPUT_WIDTH)),
        dx_gt=block(schema.local_target_columns(n), (m, n, 3)),
        base=nodes_t[:, 0].clone(),
        nodes1=block(schema.global_columns(n, True), (m, n + 1, 3)),
        weight=torch.tensor(weight, dtype=dtype),
        difficulty=diff,
    )


def normalisation_from_stats(
    stats: dict[str, Any], n_segments: int, fallback: pd.DataFrame | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(in_mean (N, 15), in_std (N, 15), out_scale (N, 3)) for :meth:`SpatioCoupledNet.set_normalisation`.

    ``stats`` is the features stage's stats.json (:func:`robot.data.features.normalisation_stats`):
    ``{"inputs": {"mean": (N, 15), "std": (N, 15)}, "targets": {"mean": (N, 3), "std": (N, 3)}}``.
    out_scale is the std of the ΔX_GT local targets. Parts missing from ``stats`` are computed
    from ``fallback`` (the training table); without one a missing part raises KeyError.
    """
    n = n_segments

    def part(section: str, key: str, cols: list[str], width: int) -> np.ndarray:
        val = (stats.get(section) or {}).get(key)
        if val is not None:
            arr = np.asarray(val, dtype=np.float64)
            if arr.shape != (n, width):
                raise ValueError(f"stats {section}.{key}: shape {arr.shape}, expected {(n, width)}")
            return arr
        if fallback is None:
            raise KeyError(f"stats has no {section}.{key} and no fallback table was given")
        a = fallback[cols].to_numpy(np.float64).reshape(-1, n, width)
        return a.mean(0) if key == "mean" else a.std(0)

    in_cols, out_cols = schema.input_columns(n), schema.local_target_columns(n)
    return (
        part("inputs", "mean", in_cols, schema.INPUT_WIDTH),
        part("inputs", "std", in_cols, schema.INPUT_WIDTH),
        part("targets", "std", out_cols, 3),
    )


def normalisation_from_frame(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same three arrays computed directly from a table (tests, synthetic data)."""
    n = schema.n_segments_of(list(df.columns))
    return normalisation_from_stats({}, n, fallback=df)
