"""`tcmodel` command line: train, refit, eval, predict, export (DESIGN.md, "Commands").

Bad input (a missing checkpoint, one of another variant, an empty glob, a shard of another
schema) exits with status 2 and one line saying what is wrong, not a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .arguments import (
    OutputError,
    check_writable,
    device_name,
    device_or_auto,
    positive_int,
    score_threshold,
)
from .config import (
    GEOMETRIES,
    PRESETS,
    REFIT_EPOCHS,
    REFIT_SAMPLES,
    TRUNK_INPUTS,
    VARIANTS,
    ConfigError,
)


def model_overrides(args: argparse.Namespace) -> dict[str, object]:
    """The model config fields that `tcmodel train`'s flags set; another geometry than the
    table frame's turns the pairs' shape and size terms off unless asked for (then the config
    refuses)."""
    out: dict[str, object] = {}
    if args.geometry:
        out["geometry"] = args.geometry
    if args.trunk_input:
        out["trunk_input"] = args.trunk_input
    for name in ("pair_shape", "pair_size", "pair_family"):
        if getattr(args, name) is not None:
            out[name] = getattr(args, name)
        elif args.geometry not in (None, "table"):
            out[name] = False
    return out


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a model on shards")
    p.add_argument("--shards", required=True, nargs="+", help="shard files, directories or globs")
    p.add_argument("--out", required=True, type=Path, help="run directory")
    p.add_argument("--variant", default="tc-grcnn-sr", choices=list(VARIANTS))
    p.add_argument("--preset", default="small", choices=list(PRESETS))
    p.add_argument(
        "--geometry",
        choices=list(GEOMETRIES),
        help="where rotations and attach points come from (docs/model.md); "
        "default: the config's, the table-frame branch",
    )
    p.add_argument(
        "--trunk-input",
        choices=list(TRUNK_INPUTS),
        help="what the trunk reads: heights above the fitted table (the default) or above the "
        "image's median depth (models before; docs/model.md, 'What the trunk reads')",
    )
    p.add_argument(
        "--pair-shape",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="add the table-frame branch's shape term to each pair's fitness (default: on "
        "with the table-frame branch, which it needs)",
    )
    p.add_argument(
        "--pair-size",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="add the size term (each object's extents in metres) to each pair's fitness "
        "(default: on with the table-frame branch, which it needs; docs/model.md, 'The pairs' "
        "size term')",
    )
    p.add_argument(
        "--pair-family",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="learn each object's tool family from the labels and add whether each part is of "
        "the tool's family to each pair's fitness (default: on with the table-frame branch, "
        "which it needs; docs/model.md, 'The pairs' family term')",
    )
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=0.001)
    p.add_argument(
        "--optimizer",
        default="adamw",
        choices=["adamw", "sgd"],
        help="adamw (default, measured to learn faster from scratch) or sgd (the paper's)",
    )
    p.add_argument("--schedule", default="cosine", choices=["cosine", "constant"])
    p.add_argument(
        "--warmup", type=int, default=200, help="steps of linear lr warm-up (at most steps/10)"
    )
    p.add_argument(
        "--detector-warmup",
        type=int,
        default=0,
        metavar="N",
        help="the first N steps train the detector alone (the pair branch's losses count 0)",
    )
    p.add_argument(
        "--detector-lr",
        type=float,
        default=1.0,
        metavar="X",
        help="the RPN's and box stage's heads at X times --lr (docs/model.md, the overfit test)",
    )
    p.add_argument(
        "--detector-weight",
        type=float,
        default=1.0,
        metavar="W",
        help="the detector's losses at W against the pair branch's in the shared trunk",
    )
    p.add_argument(
        "--pair-lr",
        type=float,
        default=1.0,
        metavar="X",
        help="the pairs' size and family terms at X times --lr",
    )
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--augment", action="store_true", help="extra depth noise and zoom")
    p.add_argument("--val", nargs="+", help="held-out shards: validation ATS, best.pt")
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--val-samples", type=int, default=100)
    p.add_argument("--ckpt-every", type=int, default=500)
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--resume", action="store_true", help="continue RUN/last.pt")
    p.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="read a job whose manifest is not complete (an interrupted run), saying so",
    )
    p.add_argument("--device", default="auto", type=device_or_auto, help="auto, cpu, cuda")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from .train import TrainArgs, train

    summary = train(
        TrainArgs(
            shards=args.shards,
            out=args.out,
            variant=args.variant,
            preset=args.preset,
            steps=args.steps,
            batch_size=args.batch_size,
            lr=args.lr,
            optimizer=args.optimizer,
            schedule=args.schedule,
            warmup=args.warmup,
            detector_warmup=args.detector_warmup,
            detector_lr=args.detector_lr,
            detector_weight=args.detector_weight,
            pair_lr=args.pair_lr,
            workers=args.workers,
            seed=args.seed,
            augment=args.augment,
            val=args.val,
            val_every=args.val_every,
            val_samples=args.val_samples,
            ckpt_every=args.ckpt_every,
            log_every=args.log_every,
            resume=args.resume,
            allow_incomplete=args.allow_incomplete,
            device=args.device,
            progress=not args.no_progress,
            model_overrides=model_overrides(args),
        )
    )
    if summary.get("rank") in (None, 0):
        print(f"wrote {args.out / 'last.pt'} after {summary['steps']} steps")
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="the metrics of DESIGN.md on held-out shards")
    p.add_argument("--shards", required=True, nargs="+")
    p.add_argument("--ckpt", required=True, nargs="+", type=Path, help="one or more checkpoints")
    p.add_argument("--out", required=True, type=Path, help="REPORT.json")
    p.add_argument("--limit", type=positive_int, help="at most this many samples")
    p.add_argument("--device", default="cpu", type=device_name, help="cpu (default), cuda")
    p.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="read a job whose manifest is not complete (an interrupted run), saying so",
    )
    p.add_argument(
        "--gt-boxes",
        action="store_true",
        help="pairs of the labelled boxes, not the detector's: fitness and geometry alone",
    )
    p.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    from .evaluate import evaluate_checkpoint, markdown_table

    check_writable(args.out)  # now, not after the whole evaluation
    if len(args.ckpt) > 1:
        check_writable(args.out.with_suffix(".md"))
    reports = [
        evaluate_checkpoint(
            c, args.shards, args.limit, args.device, args.allow_incomplete, args.gt_boxes
        )
        for c in args.ckpt
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    body = reports[0] if len(reports) == 1 else reports
    args.out.write_text(json.dumps(body, indent=2) + "\n")
    table = markdown_table(reports)
    if len(reports) > 1:
        args.out.with_suffix(".md").write_text(table)
    print(table, end="")
    return 0


def _add_refit(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "refit",
        help="a trained model's pair size and family terms fitted again on its own outputs",
    )
    p.add_argument("--ckpt", required=True, type=Path, help="a trained model (RUN/last.pt)")
    p.add_argument("--shards", required=True, nargs="+", help="training shards to record")
    p.add_argument("--val", required=True, nargs="+", help="validation shards it stops on")
    p.add_argument("--out", required=True, type=Path, help="the refitted model's checkpoint")
    p.add_argument(
        "--samples",
        type=positive_int,
        default=REFIT_SAMPLES,
        help=f"training samples recorded ({REFIT_SAMPLES})",
    )
    p.add_argument(
        "--val-samples", type=positive_int, default=2000, help="validation samples (2000)"
    )
    p.add_argument(
        "--epochs",
        type=positive_int,
        default=REFIT_EPOCHS,
        help=f"epochs of the fit ({REFIT_EPOCHS})",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--keep-above",
        type=score_threshold,
        default=0.0,
        metavar="T",
        help="keep the epoch of the best validation ATS-T(T): 0 (the default) keeps the best "
        "ATS, 0.9 a surer epoch (issue 13's recipe)",
    )
    p.add_argument(
        "--ends",
        action="store_true",
        help="the terms read each part's width, height and slant at its two ends too "
        "(ModelConfig.pair_ends): new terms, unless the model's own read them",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.set_defaults(func=_refit)


def _refit(args: argparse.Namespace) -> int:
    from .evaluate import iter_samples
    from .refit import refit

    summary_path = args.out.with_suffix(".json")
    if summary_path == args.out:
        raise OutputError(f"--out {args.out}: the summary goes beside it as .json; name a .pt")
    check_writable(args.out)  # both now, not after the record and the fit
    check_writable(summary_path)
    summary = refit(
        args.ckpt,
        iter_samples(args.shards, args.samples),
        iter_samples(args.val, args.val_samples),
        args.out,
        epochs=args.epochs,
        seed=args.seed,
        keep_above=args.keep_above,
        progress=args.progress,
        ends=args.ends,
    )
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    start, best = summary["start_val_ats"], summary["best_epoch"]
    kept = "the model's own terms kept" if best == 0 else f"epoch {best} of {args.epochs}"
    own = "none" if start is None else f"{start:.3f}"
    print(
        f"{args.out}: validation ATS (labels' boxes) {summary['val_ats']:.3f}, ATS-T(0.9) "
        f"{summary['val_ats_t0.9']:.3f}, {kept} by its {summary['kept_by']} (the model's own "
        f"terms' ATS {own}, none {summary['val_ats_without_terms']:.3f})"
    )
    return 0


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="one prediction as JSON")
    p.add_argument(
        "--ckpt",
        type=Path,
        help="checkpoint (default: the one this repository ships, or $TCMODEL_CHECKPOINT)",
    )
    p.add_argument("--shard", required=True, type=Path)
    p.add_argument("--index", required=True, type=int, help="scene index in the shard")
    p.add_argument("--device", default="cpu", type=device_name, help="cpu (default), cuda")
    p.set_defaults(func=_predict)


def _predict(args: argparse.Namespace) -> int:
    from .data import open_reader
    from .predict import load
    from .shipped import default_checkpoint

    predictor = load(args.ckpt or default_checkpoint(), device=args.device)
    reader = open_reader(args.shard)
    try:
        sample = reader[args.index]
    except KeyError as e:
        raise LookupError(str(e).strip("'\"")) from None
    body = {
        "shard": str(args.shard),
        "scene_index": args.index,
        "variant": predictor.cfg.variant,
        **predictor.predict_sample(sample).to_dict(),
    }
    print(json.dumps(body, indent=2))
    return 0


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="a small checkpoint to ship: weights and config only")
    p.add_argument("--ckpt", required=True, type=Path, help="a training checkpoint")
    p.add_argument("--out", required=True, type=Path, help="the exported checkpoint")
    p.add_argument("--full", action="store_true", help="keep float32 weights (default float16)")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from .checkpoint import export_checkpoint

    out = export_checkpoint(args.ckpt, args.out, half=not args.full)
    print(f"{out}: {out.stat().st_size / 1e6:.1f} MB")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tcmodel", description="TC-GRCNN: train, evaluate and predict tool constructions."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_train(sub)
    _add_refit(sub)
    _add_eval(sub)
    _add_predict(sub)
    _add_export(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from tcgen.shards import DatasetError

    from .checkpoint import CheckpointError
    from .data import DataError
    from .refit import RefitError
    from .train import TrainError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (
        CheckpointError,
        DataError,
        DatasetError,
        TrainError,
        RefitError,
        ConfigError,
        LookupError,
        OutputError,
    ) as e:
        print(f"tcmodel {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
