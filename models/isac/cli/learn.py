"""``isac train`` and ``isac evaluate``: the localization network F_loc and the CKM F_ckm."""

from __future__ import annotations

import argparse

PRESETS = ("tiny", "quick", "medium", "paper")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``train`` and ``evaluate`` subcommands to the ``isac`` dispatcher."""
    t = subparsers.add_parser(
        "train", help="train F_loc (Stage 1, Stage 2) and the CKM on a channel dataset",
        description="Train the localization network (backbone + position head, then one "
                    "variance head per k) and the localization CKM. Rerun the same command "
                    "to resume from the checkpoints in --out.")
    t.add_argument("--data", required=True, help="dataset folder (holds channels.h5)")
    t.add_argument("--out", required=True,
                   help="models folder (gets config.json, *.pt, ckm.safetensors)")
    t.add_argument("--preset", default="quick", choices=PRESETS, help="default: quick")
    t.add_argument("--epochs", type=int, default=None, help="Stage-1 epochs (preset's default)")
    t.add_argument("--stage2-epochs", type=int, default=None, help="Stage-2 epochs")
    t.add_argument("--head-passes", type=int, default=None,
                   help="passes of the variance heads over each Stage-2 noise draw")
    t.add_argument("--ckm-epochs", type=int, default=None, help="CKM epochs")
    t.add_argument("--width", type=int, default=None, help="backbone width")
    t.add_argument("--backbone-depth", type=int, default=None, choices=(18, 34))
    t.add_argument("--representation", default=None, choices=("angle_delay", "raw"))
    t.add_argument("--k-channel", action="store_true", default=None,
                   help="condition the backbone on k with a constant input plane")
    t.add_argument("--window", default=None, choices=("none", "hann"),
                   help="taper of the band before the delay transform")
    t.add_argument("--per-k-norm", action="store_true", default=None,
                   help="one set of batch-norm statistics and affine parameters per k")
    t.add_argument("--delay-oversampling", type=int, default=None,
                   help="zero-pad the delay transform to 400·q points, a 10/q ns grid (default 2)")
    t.add_argument("--k-balanced", action="store_true", default=None,
                   help="Stage-1 MSE balanced over k (each k's error over its running mean)")
    t.add_argument("--coord-channels", action="store_true", default=None,
                   help="append angle-bin and delay-bin coordinate planes (CoordConv)")
    t.add_argument("--delay-smoothing", default=None, choices=("none", "triangle", "binomial5"),
                   help="smooth the delay power profile (triangle: [1, 2, 1] / 4; see docs)")
    t.add_argument("--cosine-lr", action=argparse.BooleanOptionalAction, default=None,
                   help="cosine decay of the Stage-1 learning rate (on in quick, off in paper)")
    t.add_argument("--lr", type=float, default=None, help="Adam learning rate")
    t.add_argument("--seed", type=int, default=None, help="seed (default 0)")
    t.add_argument("--device", default=None, help="auto (default), cpu or cuda")
    t.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default 2; 1 is faster on a busy shared host)")
    t.set_defaults(func=run_train)

    e = subparsers.add_parser(
        "evaluate", help="evaluate F_loc and the CKM on the test split",
        description="Per-k RMSE, NLL, calibration (z², 1σ/2σ coverage) and CKM R² on the "
                    "held-out test split; writes evaluation.json, evaluation.md and variance "
                    "maps (PNG) to --out.")
    e.add_argument("--data", required=True, help="dataset folder (holds channels.h5)")
    e.add_argument("--models", required=True, help="models folder written by `isac train`")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--seed", type=int, default=1234, help="seed of the noise draw")
    e.add_argument("--map-k", type=int, nargs="+", default=[50, 200, 400],
                   help="k values of the variance maps")
    e.set_defaults(func=run_evaluate)


def run_train(args: argparse.Namespace) -> int:
    """Run ``isac train``; returns the exit code."""
    from fgraph_models.isac.learning.training import TrainConfig, train, with_overrides

    config = with_overrides(
        TrainConfig.preset(args.preset), epochs=args.epochs, stage2_epochs=args.stage2_epochs,
        head_passes=args.head_passes,
        ckm_epochs=args.ckm_epochs, width=args.width, backbone_depth=args.backbone_depth,
        representation=args.representation, k_channel=args.k_channel, window=args.window,
        per_k_norm=args.per_k_norm, k_balanced=args.k_balanced,
        delay_oversampling=args.delay_oversampling, coord_channels=args.coord_channels,
        delay_smoothing=args.delay_smoothing, cosine_lr=args.cosine_lr, lr=args.lr,
        seed=args.seed, device=args.device,
        num_threads=args.threads)
    out = train(args.data, args.out, config)
    print(f"trained models in {out}")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    """Run ``isac evaluate``; returns the exit code."""
    from fgraph_models.isac.learning.evaluation import evaluate, summary_markdown

    result = evaluate(args.data, args.models, args.out, seed=args.seed, map_ks=args.map_k)
    n = sum(1 for _ in result["per_k"])
    print(summary_markdown(result, 0).split("\n", 2)[2] if n else "")
    print(f"wrote {args.out}/evaluation.json")
    return 0
