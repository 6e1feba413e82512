"""`exostride train`, `exostride evaluate` and `exostride reproduce table1|table2|real`."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from estimator.studies.reproduce import ReproduceSettings
    from estimator.training.distributed import DataParallel

TRAIN_VARIANTS: tuple[str, ...] = ("finetuned", "poststroke_only", "unimpaired_only")


def register(sub: argparse._SubParsersAction) -> None:
    """Add this layer's subcommands to the `exostride` parser."""
    p = sub.add_parser(
        "train",
        help="train one TCN and write a model artifact (.npz)",
        description="Train one model with the paper's protocol. finetuned: pretrain on Unimpaired (random 90/10), "
        "then fine-tune all weights on every Post-stroke participant (random 90/10). poststroke_only: Post-stroke "
        "from scratch. unimpaired_only: the pretraining stage alone.",
    )
    p.add_argument("--data", required=True, type=Path, help="dataset folder, or a folder of datasets")
    p.add_argument("--out", required=True, type=Path, help="model file to write (.npz)")
    p.add_argument("--kind", choices=("tcn2out", "tcn1out"), default="tcn2out")
    p.add_argument("--variant", choices=TRAIN_VARIANTS, default="finetuned")
    _add_training_options(p)
    p.set_defaults(func=_train, parser=p)

    p = sub.add_parser(
        "evaluate",
        help="evaluate a model file on a dataset with the streaming engine, beside the zero and phase_template baselines",
        description="Run the model through the numpy streaming engine on every trial and score it beside two baselines "
        "on the same samples (past the receptive field, gt_valid = 1): zero (predicts 0) and phase_template (the mean "
        "gait-cycle curve of the model's training targets, read causally at the time since the last heel strike). "
        "Reports R², RMSE, MAE, stance/swing RMSE, stance accuracy and DF/PF peak errors of the raw and the delivered "
        "(7 Hz loop-filtered) estimate, per trial (JSON), per participant and overall. Warns on stderr when the "
        "evaluation trials overlap the model's training data or the model does not beat phase_template.",
    )
    p.add_argument("model", type=Path, help="model artifact (.npz)")
    p.add_argument("data", type=Path, help="dataset folder, or a folder of datasets")
    p.add_argument("--cohort", choices=("post_stroke", "unimpaired", "all"), default="post_stroke")
    p.add_argument(
        "--encoder",
        choices=("recorded", "segments", "foot_pitch"),
        default="recorded",
        help="encoder configuration scored: recorded (default, the loop's: the trial's encoder_angle_deg, the ankle "
        "angle from foot and shank where empty), segments (that angle everywhere), foot_pitch (the former proxy)",
    )
    p.add_argument("--participants", default=None, help="comma list: score only these participants' trials")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_evaluate, parser=p)

    model = sub.add_parser("model", help="maintain model artifacts")
    model_sub = model.add_subparsers(dest="model_command", required=True)
    p = model_sub.add_parser(
        "attach-confidence",
        help="fit the run-time confidence statistics on the model's training data and store them in the artifact",
        description="Fit the training statistics of the streaming confidence (estimator/runtime/confidence.py) and write "
        "them into the artifact. A model that lists its training trials uses those found in --data; an older model "
        "uses every trial of --cohort in --data, which must then be its training data.",
    )
    p.add_argument("model", type=Path, help="model artifact (.npz)")
    p.add_argument(
        "--data", required=True, type=Path, help="dataset folder, or a folder of datasets, holding the training data"
    )
    p.add_argument("--out", type=Path, default=None, help="model file to write (default: replace MODEL)")
    p.add_argument("--cohort", choices=("post_stroke", "unimpaired", "all"), default="all")
    p.add_argument(
        "--representation",
        choices=("hidden", "inputs", "ensemble"),
        default="hidden",
        help="what is compared with the training data (default hidden); ensemble: also train the streamed "
        "members whose disagreement is the confidence (docs/reproduction.md, minutes)",
    )
    p.add_argument(
        "--members-from",
        type=Path,
        default=None,
        help="ensemble: take the members of this model file (trained on the same trials with the same recipe) "
        "and only calibrate them to MODEL",
    )
    p.add_argument("--member-epochs", type=int, default=None, help="ensemble: epochs of each member (default 8)")
    p.add_argument(
        "--member-fraction",
        type=float,
        default=1.0,
        help="ensemble: train each member on this fraction of the training participants (its own random draw)",
    )
    p.set_defaults(func=_attach_confidence, parser=p)

    p = sub.add_parser("reproduce", help="reproduce the paper's Table I or Table II, or evaluate on real walking")
    p.add_argument(
        "table",
        choices=("table1", "table2", "real", "real-cv"),
        help="table1: feature importance; table2: model comparison; real: simulator-trained models, leave one real "
        "participant out; real-cv: simulator + real training, real participants held out by folds (docs/reproduction.md)",
    )
    p.add_argument(
        "--sim",
        "--data",
        dest="data",
        required=True,
        type=Path,
        help="folder with the Unimpaired and Post-stroke datasets (simulated)",
    )
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        help="output folder for tableN.json, tableN.md, tableN.png (real: real.json, real.md)",
    )
    p.add_argument("--max-folds", type=int, default=None, help="run only the first N leave-one-out folds")
    p.add_argument(
        "--model-out", type=Path, default=None, help="table2 only: also train and write the deployable TCN2OUT"
    )
    g = p.add_argument_group("real only (docs/reproduction.md, real walking)")
    g.add_argument(
        "--real",
        type=Path,
        default=None,
        help="real dataset folder (e.g. from exostride import c3d), one participant per person",
    )
    g.add_argument(
        "--variants",
        default="all",
        help="comma list of recipes (estimator.studies.reproduce_real.REAL_VARIANTS) or all",
    )
    g.add_argument(
        "--finetune-epochs", type=int, default=20, help="epochs of fine-tuning on the held-in real participant(s)"
    )
    g = p.add_argument_group("real-cv only (docs/reproduction.md, learning from real walking)")
    g.add_argument("--folds", type=int, default=3, help="participant folds (each real participant held out once)")
    g.add_argument("--real-repeat", type=int, default=3, help="times each real trial enters an epoch (augmented)")
    g.add_argument("--seeds", default=None, help="comma list of training seeds per fold (default: --seed)")
    g.add_argument("--sim-every", type=int, default=1, help="keep every k-th simulated trial (cheaper runs)")
    g.add_argument("--exclude", default="", help="comma list of real participants never trained on (still tested)")
    g.add_argument(
        "--confidence-epochs",
        type=int,
        default=0,
        help="also train each fold model's ensemble confidence members this many epochs and score the confidence on "
        "the held-out people (0: no confidence)",
    )
    g.add_argument(
        "--member-fraction",
        type=float,
        default=1.0,
        help="with --confidence-epochs: train each member on this fraction of the training participants",
    )
    g.add_argument(
        "--val-participants",
        default="",
        help="with --model-out: train the shipped recipe on everything but these real participants, stopping on them",
    )
    _add_training_options(p)
    p.set_defaults(func=_reproduce, parser=p)


def _add_training_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("training (defaults: the paper's protocol)")
    g.add_argument("--epochs", type=int, default=80, help="epochs per training stage (paper: 80)")
    g.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate (paper: 1e-4)")
    g.add_argument(
        "--batch-size", type=int, default=32, help="window-equivalent slots per batch (chunks in sequence mode)"
    )
    g.add_argument("--chunk-len", type=int, default=128, help="samples per sequence chunk (>= receptive field 57)")
    g.add_argument(
        "--mode",
        choices=("sequence", "windowed"),
        default="sequence",
        help="whole-chunk training or explicit 57-sample windows",
    )
    g.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda, cuda:N")
    g.add_argument("--seed", type=int, default=0, help="seed of torch, numpy and the data splits")
    g.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    g.add_argument("--hidden-channels", type=int, default=None, help="TCN channels (paper: 128)")
    g.add_argument("--dropout", type=float, default=None, help="dropout after each convolution (default 0)")
    g.add_argument("--no-progress", action="store_true", help="no tqdm progress bars")
    g = p.add_argument_group("training for transfer (docs/reproduction.md)")
    g.add_argument(
        "--target",
        choices=("net", "biological"),
        default="net",
        help="net ankle moment (default, the paper's) or net − assist / body mass",
    )
    g.add_argument(
        "--lead-ms",
        type=float,
        default=0.0,
        help="train on the moment this far ahead, to offset the assist filter and actuator delay (default 0)",
    )
    g.add_argument(
        "--inputs",
        choices=("paper", "sagittal", "sagittal_imu"),
        default="paper",
        help="paper: all 16 channels; sagittal: out-of-plane channels ignored; sagittal_imu: also the encoder (the 16-channel interface is kept)",
    )
    g.add_argument(
        "--augment",
        default="none",
        help="none (default), default (rotation,noise,bias,warp,encoder), all, or a comma list of "
        "rotation,mirror,noise,bias,warp,tempo,encoder",
    )
    g.add_argument(
        "--rotation-deg",
        type=float,
        default=15.0,
        help="largest random sensor-mounting rotation per segment (default 15)",
    )
    g.add_argument(
        "--encoder-offset-deg",
        type=float,
        default=5.0,
        help="SD of the random encoder zero drawn per chunk by the encoder augmentation (default 5)",
    )
    g.add_argument(
        "--tempo-min",
        type=float,
        default=0.7,
        help="slowest cadence factor of the tempo augmentation: half the chunks walk at k in [this, 1] (default 0.7)",
    )
    g.add_argument(
        "--push-off-weight",
        type=float,
        default=0.0,
        help="W of the torque loss (1 + W·max(moment, 0))·error²: push-off counts more (default 0, the MSE)",
    )
    g.add_argument(
        "--reference-height-m",
        type=float,
        default=None,
        help="size-scaled target: learn the moment of a walker this tall (Nm/kg × reference / height; "
        "the engine scales by the participant's height; 1.5 the reference walker, docs/reproduction.md, Body size); "
        "default: Nm/kg as recorded",
    )


def _settings(args: argparse.Namespace) -> ReproduceSettings:
    from estimator.data.augment import AugmentConfig
    from estimator.studies.reproduce import ReproduceSettings
    from estimator.training.trainer import TrainConfig

    if args.threads is not None:
        import torch

        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    train = TrainConfig(
        epochs=args.epochs,
        lr=args.lr,
        batch_size=args.batch_size,
        chunk_len=args.chunk_len,
        mode=args.mode,
        seed=args.seed,
        device=args.device,
        progress=not args.no_progress,
        target=args.target,
        lead_ms=args.lead_ms,
        inputs=args.inputs,
        push_off_weight=args.push_off_weight,
        reference_height_m=args.reference_height_m,
        augment=AugmentConfig.from_names(
            args.augment,
            rotation_deg=args.rotation_deg,
            encoder_offset_deg=args.encoder_offset_deg,
            tempo_min=args.tempo_min,
        ),
    )
    overrides = {}
    if args.hidden_channels is not None:
        overrides["n_channels"] = args.hidden_channels
    if args.dropout is not None:
        overrides["dropout"] = args.dropout
    return ReproduceSettings(
        train=train,
        tcn_overrides=overrides,
        max_folds=getattr(args, "max_folds", None),
        progress=not args.no_progress,
    )


def _command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this run: its positionals and every option not at its default."""
    parser: argparse.ArgumentParser = args.parser
    words = parser.prog.split()[1:]
    for action in parser._actions:
        value = getattr(args, action.dest, None)
        if isinstance(action, argparse._HelpAction):
            continue
        if not action.option_strings:
            words.append(str(value))
        elif value != action.default:
            flag = action.option_strings[-1]
            words.extend([flag] if isinstance(action, argparse._StoreTrueAction) else [flag, str(value)])
    return "exostride " + " ".join(shlex.quote(w) for w in words)


def _fail(message: str) -> int:
    print(f"exostride: error: {message}", file=sys.stderr)
    return 2


def _train(args: argparse.Namespace) -> int:
    """One training run; under torchrun every rank trains its shard and rank 0 alone writes and logs."""
    from estimator.training import distributed

    try:
        with distributed.session(args.device) as dp:
            return _train_rank(args, dp)
    except ValueError as exc:
        return _fail(str(exc))


def _train_rank(args: argparse.Namespace, dp: DataParallel | None) -> int:
    main = dp is None or dp.is_main
    args.no_progress = args.no_progress or not main
    try:
        settings = _settings(args)
        from estimator.data.loaded_trials import load_trials
        from estimator.training.export import to_artifact
        from estimator.training.trainer import fit

        trials = load_trials(args.data, progress=settings.progress)
        uni = [t for t in trials if t.cohort == "unimpaired"]
        ps = [t for t in trials if t.cohort == "post_stroke"]
        needed = {"finetuned": (uni, ps), "poststroke_only": (ps,), "unimpaired_only": (uni,)}[args.variant]
        if any(not group for group in needed):
            return _fail(
                f"{args.data}: variant {args.variant} needs unimpaired and/or post_stroke trials that are missing"
            )
        tcn = settings.tcn(args.kind)
        if args.variant == "poststroke_only":
            fitted = fit(tcn, ps, settings.train, desc=f"train {args.kind}")
        else:
            fitted = fit(tcn, uni, settings.train, desc=f"pretrain {args.kind}")
            if args.variant == "finetuned":
                fitted = fit(tcn, ps, settings.train, init=fitted, desc=f"fine-tune {args.kind}")
        if not main:
            return 0
        provenance = {"command": _command_line(args), "variant": args.variant, "train": settings.train.to_dict()}
        if dp is not None:
            provenance["distributed"] = dp.describe()
        artifact = to_artifact(
            fitted,
            metrics={"validation_mse": fitted.result.best_val_mse},
            provenance=provenance,
            template_trials=uni if args.variant == "unimpaired_only" else ps,
        )
        artifact.save(args.out)
    except ValueError as exc:
        return _fail(str(exc))
    print(
        f"wrote {args.out} ({artifact.model_id}); validation MSE {fitted.result.best_val_mse:.4f} at epoch {fitted.result.best_epoch}"
    )
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    try:
        from estimator.evaluation.evaluate import evaluate_model, format_evaluation
        from estimator.runtime.artifact import load_artifact

        artifact = load_artifact(args.model)
        cohorts = None if args.cohort == "all" else [args.cohort]
        wanted = None if args.participants is None else [p for p in args.participants.split(",") if p]
        report = evaluate_model(artifact, args.data, cohorts, encoder=args.encoder, participants=wanted)
    except ValueError as exc:
        return _fail(str(exc))
    for warning in report["warnings"]:
        print(f"exostride: warning: {warning}", file=sys.stderr)
    print(json.dumps(report, indent=2) if args.json else format_evaluation(report))
    return 0


def _attach_confidence(args: argparse.Namespace) -> int:
    try:
        from estimator.runtime.artifact import load_artifact
        from estimator.training.confidence_fit import attach_confidence

        artifact, note = attach_confidence(
            load_artifact(args.model),
            args.data,
            None if args.cohort == "all" else [args.cohort],
            args.representation,
            progress=True,
            members_from=None if args.members_from is None else load_artifact(args.members_from),
            member_epochs=args.member_epochs,
            member_fraction=args.member_fraction,
        )
        out = artifact.save(args.out or args.model)
    except ValueError as exc:
        return _fail(str(exc))
    if "ensemble" in artifact.confidence:
        e = artifact.confidence["ensemble"]
        print(
            f"wrote {out}: ensemble confidence from {note}; {len(e['members'])} members, stride RMSE ≈ "
            f"{e['ratio']:.2f} × member spread (confidence 0.5 at a spread of {e['zero_at_nm_per_kg'] / 2:.3f} Nm/kg)"
        )
        return 0
    q = artifact.confidence["quantiles"]
    print(
        f"wrote {out}: {args.representation} confidence from {note}; smoothed distance q50 {q['q50']:.3f}, "
        f"q95 {q['q95']:.3f} (confidence 1 up to it, 0 at {artifact.confidence['zero_at']:.3f})"
    )
    return 0


def _reproduce_real_cv(args: argparse.Namespace, settings: ReproduceSettings) -> int:
    """`reproduce real-cv`: the participant-fold study, and with --model-out the shipped recipe's model."""
    from estimator.data.loaded_trials import load_trials
    from estimator.studies import reproduce_real

    if args.real is None:
        return _fail("reproduce real-cv needs --real DIR (the real dataset)")
    names = [v.strip() for v in args.val_participants.split(",") if v.strip()]
    if args.model_out is not None:
        if not names:
            return _fail("--model-out needs --val-participants (real people to stop on, never trained on)")
        sim = load_trials(args.data, progress=settings.progress)
        real = load_trials(args.real, progress=settings.progress)
        artifact = reproduce_real.fit_sim_real(
            sim, real, settings, names, real_repeat=args.real_repeat, command=_command_line(args)
        )
        artifact.save(args.model_out)
        print(f"wrote {args.model_out} ({artifact.model_id})")
        return 0
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()] if args.seeds is not None else [args.seed]
    table = reproduce_real.run_real_cv(
        args.data,
        args.real,
        args.out,
        settings,
        n_folds=args.folds,
        real_repeat=args.real_repeat,
        seeds=seeds,
        exclude=[e.strip() for e in args.exclude.split(",") if e.strip()],
        sim_every=args.sim_every,
        command=_command_line(args),
        confidence_epochs=args.confidence_epochs,
        member_fraction=args.member_fraction,
    )
    print(f"wrote {args.out}/real_cv.json in {table['wall_time_s']:.0f} s")
    timing = table["push_off"]["recorded"]["model"]["delivered"]["pf_timing_error"]
    if timing["n"]:
        print(
            f"delivered PF timing over {timing['n']} held-out push-offs (encoder recorded): "
            f"mean |error| {timing['mean_abs']:.2f}, median {timing['median_abs']:.2f}, bias {timing['bias']:+.2f} % GC"
        )
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from estimator.training.distributed import launched_by_torchrun

    if launched_by_torchrun():  # every rank would run the whole protocol and write the same files
        return _fail("reproduce runs as one process; under torchrun only `exostride train` trains data-parallel")
    try:
        if args.max_folds is not None and args.max_folds < 1:
            return _fail(f"--max-folds must be >= 1, got {args.max_folds}")
        settings = _settings(args)
        from estimator.studies import reproduce

        if args.table == "real-cv":
            return _reproduce_real_cv(args, settings)
        if args.table == "real":
            from estimator.studies import reproduce_real

            if args.real is None:
                return _fail("reproduce real needs --real DIR (the real dataset)")
            if args.model_out is not None:
                return _fail(
                    "--model-out applies to table2 only; reproduce real writes every recipe's models to OUT/models"
                )
            table = reproduce_real.run_real(
                args.data,
                args.real,
                args.out,
                settings,
                variants=reproduce_real.parse_variants(args.variants),
                finetune_epochs=args.finetune_epochs,
                command=_command_line(args),
            )
            print((args.out / "real.md").read_text(encoding="utf-8"))
            print(f"wrote {args.out}/real.json, real.md in {table['wall_time_s']['total_s']:.0f} s")
            return 0
        if args.table == "table2":
            table = reproduce.run_table2(
                args.data, args.out, settings, model_out=args.model_out, command=_command_line(args)
            )
            print((args.out / "table2.md").read_text(encoding="utf-8"))
        else:
            if args.model_out is not None:
                return _fail("--model-out applies to table2 only")
            table = reproduce.run_table1(args.data, args.out, settings, seed=args.seed, command=_command_line(args))
            print((args.out / "table1.md").read_text(encoding="utf-8"))
    except ValueError as exc:
        return _fail(str(exc))
    print(f"wrote {args.out}/{args.table}.json, .md, .png in {table['wall_time_s']['total_s']:.0f} s")
    return 0
