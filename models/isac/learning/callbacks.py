"""The learned observation models as closed-loop callbacks (eqs. ``loc_model`` and ``cov_pred``).

* :func:`load_localizer` → :class:`LearnedLocalizer`, whose ``predict(cfr_noisy, k)`` applies
  ``F_loc`` to each sample's own band of ``k`` central subcarriers, batched, and returns positions
  and the diagonal of ``Σ^loc`` in m² (the inference-stage observation and its covariance).
* :func:`load_ckm` → :class:`NumpyCkm`, the planning-stage callback
  ``ckm(positions (n, 2), k (n,)) -> variances (n, 2)`` (the diagonal of ``Σ^ckm``), evaluated in
  numpy on the float32 weights read from ``ckm.safetensors``: at these sizes (3 → 128 → 128 → 2,
  batches of tens) numpy beats torch's per-call overhead (see ``benchmarks/bench_learned.py``).

Both loaders read only JSON, ``torch.load(..., weights_only=True)`` and safetensors, and refuse a
checkpoint trained for a different K than the caller's (``k_values=``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fgraph_models.isac.learning.checkpoints import load_json
from fgraph_models.isac.radio.features import FeatureConfig, check_cfr, make_features


def _config(models_dir: Path, k_values: Sequence[int] | None) -> dict:
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        raise ValueError(f"models directory {models_dir} does not exist")
    meta = load_json(models_dir / "config.json")
    for key in ("identity", "features", "centre", "scale"):
        if key not in meta:
            raise ValueError(f"{models_dir / 'config.json'} lacks {key!r}: not a models config")
    trained_k = [int(k) for k in meta["identity"]["k_values"]]
    if k_values is not None and [int(k) for k in k_values] != trained_k:
        raise ValueError(
            f"checkpoint in {models_dir} was trained for K = {trained_k}, "
            f"but K = {[int(k) for k in k_values]} was requested"
        )
    return meta


def _check_k(k: np.ndarray, n: int, support: np.ndarray) -> np.ndarray:
    k = np.asarray(k)
    if k.shape != (n,):
        raise ValueError(f"k must have shape ({n},), got {k.shape}")
    table = np.zeros(int(support.max()) + 2, dtype=bool)  # a lookup is ~10× faster than isin
    table[support] = True
    as_int = k.astype(np.int64)
    inside = (as_int == k) & (as_int >= 0) & (as_int < table.size)
    inside[inside] = table[as_int[inside]]
    outside = ~inside
    if outside.any():
        raise ValueError(f"k values {np.unique(k[outside]).tolist()} are outside the support "
                         f"K = {support.tolist()}")
    return k.astype(np.int64)


def _check_positions(positions: np.ndarray) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (n, 2), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions has NaN or infinite entries")
    return positions


class LearnedLocalizer:
    """``F_loc`` loaded for inference (CPU or the given torch device)."""

    def __init__(self, models_dir: Path | str, k_values: Sequence[int] | None = None,
                 device: str = "cpu", batch_size: int = 256) -> None:
        import torch

        from fgraph_models.isac.learning.checkpoints import load_state
        from fgraph_models.isac.learning.training import TrainConfig, build_localizer

        self.models_dir = Path(models_dir)
        meta = _config(self.models_dir, k_values)
        train_cfg = {k: v for k, v in meta["train"].items()
                     if k in TrainConfig.__dataclass_fields__}
        self.config = TrainConfig(**train_cfg)
        self.features = FeatureConfig(**meta["features"])
        self.k_values = np.array(self.config.k_values, dtype=np.int64)
        self.centre = np.array(meta["centre"])
        self.scale = np.array(meta["scale"])
        self.device = torch.device(device)
        self.batch_size = int(batch_size)
        state = load_state(self.models_dir / "localizer.pt")
        if state.get("stage") != "stage2":
            raise ValueError(f"{self.models_dir / 'localizer.pt'} has not finished Stage 2 "
                             f"(stage={state.get('stage')!r}); train it to the end first")
        self.model = build_localizer(self.config, self.features)
        try:
            self.model.load_state_dict(state["model"])
        except RuntimeError as err:
            raise ValueError(f"{self.models_dir / 'localizer.pt'} does not match its config: "
                             f"{str(err)[:400]}") from err
        self.model.to(self.device).eval()

    def predict(self, cfr_noisy: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(n, 2)`` and variances ``(n, 2)`` (m²) from noisy CFRs ``(n, 16, 400)``.

        Each sample is cut to its own band of ``k[i]`` central subcarriers; ``k[i]`` ∈ K.
        """
        import torch

        cfr = check_cfr(cfr_noisy, "cfr_noisy")
        k = _check_k(k, cfr.shape[0], self.k_values)
        pos, var = np.empty((len(k), 2)), np.empty((len(k), 2))
        with torch.no_grad():
            for i in range(0, len(k), self.batch_size):
                sl = slice(i, i + self.batch_size)
                x = torch.from_numpy(make_features(cfr[sl], k[sl], self.features))
                p, lv = self.model(x.to(self.device), torch.from_numpy(k[sl]).to(self.device))
                pos[sl] = p.cpu().double().numpy() * self.scale + self.centre
                var[sl] = np.exp(lv.cpu().double().numpy()) * self.scale**2
        return pos, var


def load_localizer(models_dir: Path | str, k_values: Sequence[int] | None = None,
                   device: str = "cpu") -> LearnedLocalizer:
    """Load ``F_loc`` from ``models_dir`` (``config.json`` + ``localizer.pt``)."""
    return LearnedLocalizer(models_dir, k_values, device)


class NumpyCkm:
    """``F_ckm`` in numpy float32: ``ckm(positions (n, 2), k (n,)) -> variances (n, 2)`` in m²."""

    def __init__(self, weights: dict[str, np.ndarray], centre: np.ndarray, scale: np.ndarray,
                 k_values: np.ndarray) -> None:
        names = [("net.0.weight", "net.0.bias"), ("net.2.weight", "net.2.bias"),
                 ("net.4.weight", "net.4.bias")]
        try:
            self.layers = [(np.ascontiguousarray(weights[w].T, dtype=np.float32),
                            np.asarray(weights[b], dtype=np.float32)) for w, b in names]
        except KeyError as err:
            raise ValueError(f"CKM weights lack tensor {err}; found {sorted(weights)}") from err
        self.centre = np.asarray(centre, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.k_values = np.asarray(k_values, dtype=np.int64)

    def log_variances(self, positions: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Natural-log variances ``(n, 2)`` (eq. ``cov_mlp``)."""
        positions = _check_positions(positions)
        k = _check_k(k, positions.shape[0], self.k_values)
        h = np.empty((positions.shape[0], 3), dtype=np.float32)
        h[:, :2] = (positions - self.centre) / self.scale
        h[:, 2] = k / 400.0
        (w0, b0), (w1, b1), (w2, b2) = self.layers
        h = np.maximum(h @ w0 + b0, 0)
        h = np.maximum(h @ w1 + b1, 0)
        return (h @ w2 + b2).astype(np.float64)

    def __call__(self, positions: np.ndarray, k: np.ndarray) -> np.ndarray:
        return np.exp(self.log_variances(positions, k))


def load_ckm(models_dir: Path | str, k_values: Sequence[int] | None = None) -> NumpyCkm:
    """Load ``F_ckm`` from ``models_dir`` (``config.json``, ``ckm.safetensors``); no torch."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    models_dir = Path(models_dir)
    meta = _config(models_dir, k_values)
    path = models_dir / "ckm.safetensors"
    if not path.is_file():
        raise ValueError(f"CKM weights {path} do not exist (train the CKM first)")
    try:
        weights = load_file(str(path))
    except (SafetensorError, OSError) as err:
        raise ValueError(f"CKM weights {path} are corrupt: {err}") from err
    return NumpyCkm(weights, np.array(meta["centre"]), np.array(meta["scale"]),
                    np.array(meta["identity"]["k_values"]))
