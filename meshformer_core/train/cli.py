"""Subcommands of the network: model-info, data (build / procedural), train, plot.

`register(subparsers)` adds them to the `meshformer` parser (cli.py); `python -m
meshformer_core.train ARGS` (what torchrun starts) runs `train` with the same flags.
"""

import argparse
import json
import logging
import sys
from dataclasses import fields


def _flag_type(annotation):
    """int / float / str of a TrainConfig field type (Optional[X] -> X)."""
    if annotation in (int, float, str):
        return annotation
    return next(a for a in getattr(annotation, "__args__", ()) if a is not type(None))


DATA_IMAGE_SIZE = 128  # px: view size of `data` samples without --config or --image-size
DATA_SDF_RES = 64  # SDF lattice cells per side of `data` samples without --config or --sdf-res
CONFIG_HELP = "the network's configuration (tiny, small, paper); --model is the same flag"


def _add_config_flag(p, default, helptext=CONFIG_HELP) -> None:
    """--config NAME (alias --model) of every subcommand that names a network configuration."""
    p.add_argument("--config", "--model", dest="model", default=default, metavar="NAME",
                   help=helptext)


def _add_train_flags(p) -> None:
    """One flag per TrainConfig field (--max-steps for max_steps, --no-resume for resume ...);
    the field `model` is --config (alias --model), as everywhere."""
    from meshformer_core.train.config import TrainConfig

    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.name == "model":
            _add_config_flag(p, f.default)
        elif f.type is bool:
            p.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            p.add_argument(flag, dest=f.name, type=_flag_type(f.type), default=f.default)


def register(sub) -> None:
    """Add model-info, data, train and plot to an argparse subparsers object."""
    p = sub.add_parser("model-info", help="parameter count of each part of a network config")
    _add_config_flag(p, "small")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=cmd_model_info)

    p = sub.add_parser("data", help="make training samples")
    data_sub = p.add_subparsers(dest="data_command", required=True)
    for name, helptext in (("build", "samples from a folder of meshes (OBJ, PLY, GLB, ...)"),
                           ("procedural", "samples of generated CSG / superquadric shapes")):
        q = data_sub.add_parser(name, help=helptext)
        if name == "build":
            q.add_argument("mesh_dir")
        q.add_argument("out")
        if name == "procedural":
            q.add_argument("--count", type=int, required=True)
            q.add_argument("--heldout", type=int, default=0,
                           help="also write this many held-out shapes to OUT/heldout (and the "
                                "training shapes to OUT/train)")
        q.add_argument("--shard", default="0/1", help="K/N: this process makes item i when i %% N == K")
        q.add_argument("--rotations", type=int, default=1, help="random rotations per shape (paper: 10)")
        _add_config_flag(q, None, "take --image-size and --sdf-res from this network "
                                  "configuration (tiny, small, paper); --model is the same flag")
        q.add_argument("--image-size", type=int,
                       help=f"view size in px (default: the config's, else {DATA_IMAGE_SIZE})")
        q.add_argument("--sdf-res", type=int,
                       help="SDF lattice cells per side (default: the config's, else "
                            f"{DATA_SDF_RES}; paper: 512)")
        q.add_argument("--seed", type=int, default=0)
        q.set_defaults(handler=cmd_data)

    p = sub.add_parser("train", help="train the network (torchrun: python -m meshformer_core.train)")
    _add_train_flags(p)
    p.set_defaults(handler=cmd_train)

    p = sub.add_parser("plot", help="loss curves and held-out scores of a run -> RUN_DIR/curves.png")
    p.add_argument("run_dir")
    p.add_argument("-o", "--out", help="PNG path (default RUN_DIR/curves.png)")
    p.set_defaults(handler=cmd_plot)


def cmd_model_info(args) -> int:
    from meshformer_core.model.config import get_config
    from meshformer_core.model.meshformer import build_model, count_parameters

    counts = count_parameters(build_model(get_config(args.model), device="meta"))
    if args.json:
        print(json.dumps({"config": args.model, "parameters": counts}, indent=2))
    else:
        for name, n in counts.items():
            print(f"{name:20s} {n:>14,d}")
    return 0


def cmd_data(args) -> int:
    from meshformer_core.data.build import (SampleOptions, build_from_meshes, build_procedural, parse_shard, )

    image_size, sdf_res = DATA_IMAGE_SIZE, DATA_SDF_RES
    if args.model:
        from meshformer_core.model.config import get_config

        config = get_config(args.model)
        image_size, sdf_res = config.image_size, config.sdf_res
    options = SampleOptions(image_size=args.image_size or image_size, sdf_res=args.sdf_res or sdf_res,
                            rotations=args.rotations)
    shard = parse_shard(args.shard)
    progress = getattr(args, "reporter", None)
    report = (lambda f, m: progress.progress("data", f, m)) if progress else None
    if args.data_command == "build":
        paths = build_from_meshes(args.mesh_dir, args.out, options, shard, args.seed, report)
    elif args.heldout:
        paths = build_procedural(f"{args.out}/train", args.count, options, args.seed, shard, report)
        paths += build_procedural(f"{args.out}/heldout", args.heldout, options, args.seed + 1,
                                  shard, report)
    else:
        paths = build_procedural(args.out, args.count, options, args.seed, shard, report)
    print(json.dumps({"samples": len(paths), "out": args.out}))
    return 0


def cmd_train(args) -> int:
    import torch

    from meshformer_core.train.trainer import TrainConfig, Trainer

    if getattr(args, "threads", 0) > 0:  # `meshformer --threads N train` sets it before this
        torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})
    step = Trainer(cfg).run()
    print(json.dumps({"steps": step, "out": cfg.out}))
    return 0


def cmd_plot(args) -> int:
    from meshformer_core.train.plot import plot_run

    print(plot_run(args.run_dir, args.out))
    return 0


def main(argv=None) -> int:
    """`python -m meshformer_core.train [train flags]` (for torchrun)."""
    parser = argparse.ArgumentParser(prog="python -m meshformer_core.train")
    _add_train_flags(parser)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    return cmd_train(parser.parse_args(argv))
