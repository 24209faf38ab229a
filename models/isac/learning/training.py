"""Training of ``F_loc`` (two stages) and ``F_ckm`` (Sec. IV-C, ``subsec:training``).

* **Stage 1** trains the backbone and the position head with the MSE over the 2-D position, on
  the ``stage1`` split with data from all k: every epoch each sample gets a k drawn uniformly
  from K and a fresh noise draw. With ``k_balanced`` each sample's squared error is divided by
  a running mean (detached) of its own k's, so every k pulls on the shared backbone equally.
  With ``cosine_lr`` the Stage-1 learning rate follows ``lr · (1 + cos(π e / epochs)) / 2``.
* **Stage 2** freezes the backbone (batch norm in inference mode) and trains the |K| variance
  heads with the Gaussian NLL (the ``L_var`` of Sec. IV-C, :func:`gaussian_nll`) on the disjoint
  ``stage2`` split. An epoch is one fresh noise draw of the split for every k through the frozen
  network, then ``head_passes`` passes of the heads over those features. Each head's output bias
  starts at the log of its k's mean squared error on the first draw (a data-dependent start;
  the NLL then learns the dependence on position).
* **CKM** (eq. ``loss_ckm``): the trained ``F_loc`` predicts log-variances at ``ckm_positions``
  positions from the non-test splits for all k (``ckm_noise_draws`` noise draws each); the MLP
  (l_x, l_y, k) → log σ² regresses them with the log-space MSE.

Adam throughout. ``models_dir`` receives ``config.json`` (written once; a resumed run must match
it), ``localizer.pt`` and ``ckm.pt`` (state dicts + optimiser + progress, rewritten atomically
after every epoch, so an interrupted run resumes at its last finished epoch with the same
random streams), and ``ckm.safetensors`` (the CKM's float32 weights for the numpy callback).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from fgraph_models.isac.learning.checkpoints import load_json, load_state, save_json, save_state
from fgraph_models.isac.learning.nets import LocalizationCkm, Localizer
from fgraph_models.isac.learning.noise import add_noise
from fgraph_models.isac.radio.dataset import load_split, noise_variance
from fgraph_models.isac.radio.features import FeatureConfig, make_features, reference_amplitude
from fgraph_models.isac.store import set_aside

K_PAPER = (50, 100, 150, 200, 250, 300, 350, 400)
DEPTHS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}
#: Fields that define the trained model: a resumed run or a loader must agree on them.
IDENTITY_FIELDS = ("k_values", "backbone_depth", "width", "representation", "n_delay",
                   "delay_oversampling", "k_channel", "window", "per_k_norm", "k_balanced",
                   "coord_channels", "delay_smoothing", "seed")


@dataclass(frozen=True)
class TrainConfig:
    """Options of ``isac train``; :meth:`preset` gives ``quick``, ``medium``, ``paper``,
    ``tiny``."""

    k_values: tuple[int, ...] = K_PAPER
    backbone_depth: int = 34
    width: int = 64
    representation: str = "angle_delay"
    n_delay: int = 128
    delay_oversampling: int = 2
    k_channel: bool = False
    window: str = "none"
    per_k_norm: bool = False
    k_balanced: bool = False
    coord_channels: bool = False
    delay_smoothing: str = "binomial5"
    cosine_lr: bool = False
    epochs: int = 200
    stage2_epochs: int = 200
    head_passes: int = 4
    ckm_epochs: int = 200
    ckm_positions: int = 20000
    ckm_noise_draws: int = 2
    lr: float = 1e-4
    batch_size: int = 64
    seed: int = 0
    device: str = "auto"
    num_threads: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "k_values", tuple(int(k) for k in self.k_values))
        if self.backbone_depth not in DEPTHS:
            raise ValueError(f"backbone_depth must be one of {sorted(DEPTHS)}, got "
                             f"{self.backbone_depth}")
        for name in ("width", "epochs", "stage2_epochs", "head_passes", "ckm_epochs",
                     "ckm_positions", "ckm_noise_draws", "batch_size", "num_threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr}")
        if sorted(set(self.k_values)) != list(self.k_values) or not all(
            0 < k <= 400 for k in self.k_values
        ):
            raise ValueError(f"TrainConfig.k_values must increase within 1..400, got "
                             f"{self.k_values}")

    @staticmethod
    def preset(name: str, **overrides: Any) -> TrainConfig:
        """``quick`` (ResNet-18, width 16, minutes on 2 CPU cores), ``medium`` (ResNet-18,
        width 24), ``paper`` or ``tiny``."""
        presets = {
            "paper": {},
            "quick": dict(backbone_depth=18, width=16, epochs=60, cosine_lr=True, stage2_epochs=6,
                          head_passes=2, ckm_epochs=60, ckm_positions=3000, ckm_noise_draws=1,
                          lr=1e-3),
            # 15,000 training positions (the dataset's medium preset), a wider backbone
            "medium": dict(backbone_depth=18, width=24, epochs=40, cosine_lr=True,
                           stage2_epochs=6, head_passes=2, ckm_epochs=60, ckm_positions=6000,
                           ckm_noise_draws=1, lr=1e-3),
            "tiny": dict(backbone_depth=18, width=4, epochs=1, stage2_epochs=1,
                         head_passes=1, ckm_epochs=2, ckm_positions=40, batch_size=8),
        }
        if name not in presets:
            raise ValueError(f"preset must be one of {sorted(presets)}, got {name!r}")
        return TrainConfig(**{**presets[name], **overrides})

    def identity(self) -> dict[str, Any]:
        return {f: (list(v) if isinstance(v := getattr(self, f), tuple) else v)
                for f in IDENTITY_FIELDS}


def gaussian_nll(log_var: torch.Tensor, err: torch.Tensor) -> torch.Tensor:
    """``L_var`` of Sec. IV-C: ``1/(2N) Σ_n Σ_d (log σ²_{d,n} + e²_{d,n} / σ²_{d,n})``."""
    return 0.5 * (log_var + err.square() * torch.exp(-log_var)).sum(dim=-1).mean()


def ckm_loss(log_var_ckm: torch.Tensor, log_var_loc: torch.Tensor) -> torch.Tensor:
    """Eq. ``loss_ckm``: ``1/(2N) Σ_n Σ_d (log σ²_ckm − log σ²_loc)²``."""
    return 0.5 * (log_var_ckm - log_var_loc).square().sum(dim=-1).mean()


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def build_localizer(config: TrainConfig, features: FeatureConfig) -> Localizer:
    return Localizer(features.in_channels, config.k_values, DEPTHS[config.backbone_depth],
                     config.width, per_k_norm=config.per_k_norm)


@dataclass
class _Run:
    """Everything a training stage needs: data, normalisation, devices and random streams."""

    config: TrainConfig
    out: Path
    features: FeatureConfig
    centre: np.ndarray
    scale: np.ndarray
    noise_var: float
    device: torch.device
    rng: np.random.Generator = field(repr=False)
    meta: dict[str, Any] = field(default_factory=dict)

    def inputs(self, cfr: np.ndarray, k: np.ndarray) -> torch.Tensor:
        noisy = add_noise(cfr, self.noise_var, self.rng)
        return torch.from_numpy(make_features(noisy, k, self.features)).to(self.device)

    def target(self, positions: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(((positions - self.centre) / self.scale).astype(np.float32)).to(
            self.device)


def _progress(run: _Run, stage: str, epoch: int, model: torch.nn.Module,
              opt: torch.optim.Optimizer, path: Path, **extra: Any) -> None:
    save_state(path, {
        "model": model.state_dict(), "optimizer": opt.state_dict(), "stage": stage,
        "epoch": epoch, "numpy_rng": json.dumps(run.rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(), **extra,
    })


def _resume(run: _Run, path: Path, model: torch.nn.Module) -> dict[str, Any] | None:
    """The checkpoint at ``path`` loaded into ``model`` (and the random streams), or ``None``
    to start afresh: when there is none, or when it cannot be read (named on stderr and moved
    aside, so that part is trained again instead of failing)."""
    if not path.is_file():
        return None
    try:
        state = load_state(path)
    except ValueError as err:
        set_aside(path, f"checkpoint {path}", str(err).split(": ", 1)[-1],
                  "training that part again")
        return None
    model.load_state_dict(state["model"])
    run.rng.bit_generator.state = json.loads(state["numpy_rng"])
    torch.set_rng_state(state["torch_rng"])
    return state


def _stage1(run: _Run, model: Localizer, data) -> None:
    cfg, path = run.config, run.out / "localizer.pt"
    opt = torch.optim.Adam([*model.backbone.parameters(), *model.position_head.parameters()],
                           lr=cfg.lr)
    state = _resume(run, path, model)
    start = 0
    # k-balanced MSE: each sample's squared error over a running mean of its k's (detached)
    k_mse = torch.ones(len(cfg.k_values), device=run.device)
    if state is not None:
        if state["stage"] != "stage1":
            return
        opt.load_state_dict(state["optimizer"])
        start = int(state["epoch"])
        k_mse = state.get("k_mse", k_mse).to(run.device)
    k_values = np.array(cfg.k_values)
    n = len(data)
    for epoch in tqdm(range(start, cfg.epochs), desc="stage 1 (backbone + position)",
                      initial=start, total=cfg.epochs, leave=False):
        if cfg.cosine_lr:  # a function of the epoch alone, so resuming needs no extra state
            for group in opt.param_groups:
                group["lr"] = float(cfg.lr * 0.5 * (1 + np.cos(np.pi * epoch / cfg.epochs)))
        model.train()
        order = run.rng.permutation(n)
        if cfg.per_k_norm:  # one k per batch, so each k's batch norm sees a full batch
            ks = np.empty(n, dtype=np.int64)
            for i in range(0, n, cfg.batch_size):
                ks[order[i:i + cfg.batch_size]] = run.rng.choice(k_values)
        else:
            ks = run.rng.choice(k_values, n)
        for i in range(0, n, cfg.batch_size):
            idx = np.sort(order[i:i + cfg.batch_size])
            if idx.size < 2:  # batch norm needs two samples
                continue
            x = run.inputs(data.cfr[idx], ks[idx])
            k_batch = torch.from_numpy(ks[idx]).to(run.device)
            pos, _ = model(x, k_batch)
            if cfg.k_balanced:
                sq = (pos - run.target(data.positions[idx])).square().sum(dim=1)
                j = model.head_index(k_batch)
                with torch.no_grad():
                    for g in torch.unique(j).tolist():
                        k_mse[g] = 0.98 * k_mse[g] + 0.02 * sq[j == g].mean()
                loss = (sq / k_mse[j]).mean() / 2
            else:
                loss = torch.nn.functional.mse_loss(pos, run.target(data.positions[idx]))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        _progress(run, "stage1", epoch + 1, model, opt, path, k_mse=k_mse.cpu())


@torch.no_grad()
def frozen_outputs(run: _Run, model: Localizer, cfr: np.ndarray, k: int,
                   batch: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Backbone features and position predictions (normalised frame) for one k, fresh noise."""
    model.eval()
    feats, preds = [], []
    for i in range(0, cfr.shape[0], batch):
        ks = np.full(min(batch, cfr.shape[0] - i), k)
        f = model.features(run.inputs(cfr[i:i + batch], ks), torch.from_numpy(ks).to(run.device))
        feats.append(f)
        preds.append(model.position_head(f))
    return torch.cat(feats), torch.cat(preds)


def _stage2(run: _Run, model: Localizer, data) -> None:
    cfg, path = run.config, run.out / "localizer.pt"
    for p in [*model.backbone.parameters(), *model.position_head.parameters()]:
        p.requires_grad_(False)
    opt = torch.optim.Adam(model.variance_heads.parameters(), lr=cfg.lr)
    state = _resume(run, path, model)
    start = 0
    if state is not None and state["stage"] == "stage2":
        opt.load_state_dict(state["optimizer"])
        start = int(state["epoch"])
    target = run.target(data.positions)
    n = len(data)
    for epoch in tqdm(range(start, cfg.stage2_epochs), desc="stage 2 (variance heads)",
                      initial=start, total=cfg.stage2_epochs, leave=False):
        draws = []
        for j, k in enumerate(cfg.k_values):
            feats, pred = frozen_outputs(run, model, data.cfr, k)
            err = target - pred
            if epoch == 0:  # data-dependent start: bias = log mean squared error of this k
                with torch.no_grad():
                    model.variance_heads[j][-1].bias.copy_(torch.log(err.square().mean(0)
                                                                     + 1e-12))
            draws.append((feats, err))
        model.train()  # heads only; the backbone's batch norm is not used below
        for _ in range(cfg.head_passes):
            order = torch.from_numpy(run.rng.permutation(n)).to(run.device)
            for i in range(0, n, cfg.batch_size):
                idx = order[i:i + cfg.batch_size]
                loss = sum(gaussian_nll(model.variance_heads[j](f[idx]), e[idx])
                           for j, (f, e) in enumerate(draws)) / len(draws)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        _progress(run, "stage2", epoch + 1, model, opt, path)


def ckm_inputs(positions: np.ndarray, k: np.ndarray, centre: np.ndarray,
               scale: np.ndarray) -> np.ndarray:
    """The CKM's normalised input ``((l − centre) / scale, k / 400)``, ``(n, 3)`` float32."""
    return np.column_stack([(positions - centre) / scale, np.asarray(k) / 400.0]).astype(
        np.float32)


def ckm_targets(run: _Run, model: Localizer, cfr: np.ndarray,
                positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F_loc's log-variances in m² at ``positions`` for all k and noise draws: (inputs, targets)."""
    xs, ys = [], []
    log_scale2 = torch.from_numpy(2 * np.log(run.scale).astype(np.float32)).to(run.device)
    for _ in range(run.config.ckm_noise_draws):
        for k in run.config.k_values:
            feats, _ = frozen_outputs(run, model, cfr, k)
            with torch.no_grad():
                lv = model.log_variances(feats, torch.full((len(cfr),), k, device=run.device))
            ys.append((lv + log_scale2).cpu().numpy())
            xs.append(ckm_inputs(positions, np.full(len(cfr), k), run.centre, run.scale))
    return np.concatenate(xs), np.concatenate(ys)


def _train_ckm(run: _Run, model: Localizer, pool) -> LocalizationCkm:
    cfg, path = run.config, run.out / "ckm.pt"
    ckm = LocalizationCkm().to(run.device)
    opt = torch.optim.Adam(ckm.parameters(), lr=cfg.lr)
    state = _resume(run, path, ckm)
    start = 0 if state is None else int(state["epoch"])
    if state is not None:
        opt.load_state_dict(state["optimizer"])
    # targets are a deterministic function of the stream position at which they are drawn
    data_rng = np.random.default_rng([cfg.seed, 7])
    keep = data_rng.permutation(len(pool[0]))[: cfg.ckm_positions]
    saved_rng = run.rng
    run.rng = data_rng
    x, y = ckm_targets(run, model, pool[1][keep], pool[0][keep])
    run.rng = saved_rng
    x_t, y_t = torch.from_numpy(x).to(run.device), torch.from_numpy(y).to(run.device)
    if state is None:
        with torch.no_grad():
            ckm.net[-1].bias.copy_(y_t.mean(0))
    for epoch in tqdm(range(start, cfg.ckm_epochs), desc="CKM", initial=start,
                      total=cfg.ckm_epochs, leave=False):
        order = torch.from_numpy(run.rng.permutation(len(x))).to(run.device)
        for i in range(0, len(x), cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            loss = ckm_loss(ckm(x_t[idx]), y_t[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        _progress(run, "ckm", epoch + 1, ckm, opt, path)
    return ckm


def export_ckm(ckm: LocalizationCkm, path: Path) -> None:
    """Write the CKM's float32 weights as safetensors (read by
    ``fgraph_models.isac.learning.callbacks.load_ckm``)."""
    from safetensors.numpy import save

    from fgraph_models.isac.store import write_bytes_atomic

    tensors = {k: v.detach().cpu().numpy().astype(np.float32)
               for k, v in ckm.state_dict().items()}
    write_bytes_atomic(path, save(tensors))


def _prepare(data_dir: Path, out: Path, config: TrainConfig, stage1) -> _Run:
    centre = stage1.positions.mean(axis=0)
    scale = stage1.positions.std(axis=0) + 1e-6
    features = FeatureConfig(config.representation, config.n_delay,
                             reference_amplitude(stage1.cfr), config.k_channel, config.window,
                             config.delay_oversampling, config.coord_channels,
                             delay_smoothing=config.delay_smoothing)
    meta = {"train": asdict(config), "features": features.to_dict(),
            "centre": centre.tolist(), "scale": scale.tolist(),
            "identity": config.identity(), "data": str(data_dir)}
    cfg_path = out / "config.json"
    if cfg_path.is_file():
        old = load_json(cfg_path)
        if old.get("identity") != meta["identity"] or old.get("features") != meta["features"]:
            raise ValueError(
                f"{cfg_path} belongs to a different model ({old.get('identity')}); "
                f"refusing to resume it with {meta['identity']} — use a new --out directory"
            )
    out.mkdir(parents=True, exist_ok=True)
    save_json(cfg_path, meta)
    return _Run(config, out, features, centre, scale, noise_variance(data_dir),
                resolve_device(config.device), np.random.default_rng(config.seed), meta)


def train(data_dir: Path | str, out_dir: Path | str, config: TrainConfig) -> Path:
    """Train F_loc (stages 1 and 2) and F_ckm on ``data_dir``; write everything to ``out_dir``.

    Resumes from the checkpoints already in ``out_dir`` (same identity fields required).
    Returns ``out_dir``.
    """
    data_dir, out = Path(data_dir), Path(out_dir)
    torch.set_num_threads(config.num_threads)
    torch.manual_seed(config.seed)
    stage1 = load_split(data_dir, "stage1")
    stage2 = load_split(data_dir, "stage2")
    run = _prepare(data_dir, out, config, stage1)
    model = build_localizer(config, run.features).to(run.device)
    _stage1(run, model, stage1)
    _stage2(run, model, stage2)
    pool = (np.concatenate([stage1.positions, stage2.positions]),
            np.concatenate([stage1.cfr, stage2.cfr]))
    ckm = _train_ckm(run, model, pool)
    export_ckm(ckm, out / "ckm.safetensors")
    save_json(out / "config.json", {**run.meta, "complete": True})
    return out


def with_overrides(config: TrainConfig, **overrides: Any) -> TrainConfig:
    """``config`` with the non-``None`` overrides applied."""
    return replace(config, **{k: v for k, v in overrides.items() if v is not None})
