"""`door-rl detect dataset | train | eval | predict | protocol`: the handle detector.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from door_rl.cli.options import add_dataclass_args, picked, positive_int
from door_rl.cli.train import write_result


def cmd_detect(args: argparse.Namespace) -> int:
    from door_rl.perception import dataset, train_detector
    from door_rl.perception.config import DatasetConfig, DetectorTrainConfig

    if args.detect_command == "dataset":
        renderer = dataset.Renderer(DatasetConfig(**picked(args, DatasetConfig)))
        out = dataset.write(args.out, renderer, seed=args.seed, count=args.images)
        print(f"wrote {args.images} images ({renderer.config.width}x{renderer.config.height}) to {out}")
        return 0
    if args.detect_command == "train":
        config = DetectorTrainConfig(**picked(args, DetectorTrainConfig))
        summary = train_detector.train(args.data, args.out, config)
        print(f"done: {summary['steps']} steps in {summary['wall_s']:.0f} s ({summary['compile_s']:.0f} s compiling); "
              f"run in {args.out}")
        return 0
    if args.detect_command == "protocol":
        from door_rl.perception import protocol

        detect_fn = None
        if args.detector:
            model_config, params = train_detector.load(args.detector)
            detect_fn = lambda images: train_detector.detect(model_config, params, images)  # noqa: E731
        texts = args.resolution or []
        for resolution in map(protocol.parse_resolution, texts) if texts else [protocol.DEFAULT_RESOLUTION]:
            protocol.run_protocol(resolution, args.handle, args.per_distance, args.seed, detect_fn=detect_fn,
                                  out_dir=args.out, log=print, depth_noise_std_m_per_m2=args.depth_noise)
        return 0
    if args.detect_command == "predict":
        results = train_detector.predict(args.run, args.images, score_threshold=args.score_threshold, draw_dir=args.draw)
        text = json.dumps(results, indent=1)
        if args.out:
            Path(args.out).write_text(text)
        for r in results:
            found = ", ".join(f"{c} {s:.2f} at ({', '.join(f'{v:.0f}' for v in b)})"
                              for b, s, c in zip(r["boxes"], r["scores"], r["classes"])) or "no handle"
            print(f"{r['image']}: {found}")
        return 0
    result = train_detector.evaluate(args.run, args.data, score_threshold=args.score_threshold, figures_dir=args.figures)
    out = write_result(args.run, args.out, Path(args.data).name, result)
    o = result["overall"]
    print(f"precision {o['precision']:.3f}  recall {o['recall']:.3f}  mAP@0.5 {o['map50']:.3f}  "
          f"mAP@0.5:0.95 {o['map50_95']:.3f} on {o['images']} images; written to {out}")
    return 0


def add_parser(sub) -> None:
    """The `detect` subcommand and its own subcommands."""
    p = sub.add_parser("detect", help="the handle detector: dataset | train | eval | predict | protocol")
    dsub = p.add_subparsers(dest="detect_command", required=True)
    from door_rl.perception.config import DatasetConfig, DetectorTrainConfig

    q = dsub.add_parser("dataset", help="render a synthetic handle dataset")
    q.add_argument("--out", required=True, help="dataset directory to write")
    q.add_argument("--images", type=positive_int, default=1000, help="number of images (default 1000)")
    q.add_argument("--seed", type=int, default=0, help="dataset seed (use other seeds for held-out sets)")
    add_dataclass_args(q, DatasetConfig)
    q = dsub.add_parser("train", help="train the detector on a dataset")
    q.add_argument("--data", required=True, help="dataset directory")
    q.add_argument("--out", required=True, help="run directory to create")
    add_dataclass_args(q, DetectorTrainConfig)
    q = dsub.add_parser("eval", help="precision, recall and mAP of a detector run on a dataset")
    q.add_argument("run", help="detector run directory")
    q.add_argument("--data", required=True, help="dataset directory (a held-out seed)")
    q.add_argument("--score-threshold", type=float, default=0.5, help="score above which a box counts (default 0.5)")
    q.add_argument("--figures", metavar="DIR", help="also write pr_curve.png and examples.png here")
    q.add_argument("--out", metavar="DIR", help="folder for the result JSON (default: the run directory; "
                                                "runs/eval/NAME for a kept detector, whose folder is left as it is)")
    q = dsub.add_parser("protocol", help="the paper's positioning protocol: K = L/x against D, the fit, the errors")
    q.add_argument("--detector", metavar="RUN", help="also use this detector's boxes (else segmentation boxes only)")
    q.add_argument("--resolution", action="append", metavar="WxH", help="image size, repeatable (default 320x240)")
    q.add_argument("--handle", default="lever", choices=("lever", "knob", "pull_bar"))
    q.add_argument("--per-distance", type=positive_int, default=10, help="measurements per distance (default 10)")
    q.add_argument("--seed", type=int, default=0, help="seed of the fit set (check sets use the next two)")
    q.add_argument("--out", help="folder for the figure (and data/ for the JSON summary)")
    q.add_argument("--depth-noise", type=float, default=0.0, metavar="K",
                   help="the depth method's depth noise: std K·z² per pixel, K in [0, 0.02] 1/m (default 0: exact)")
    q = dsub.add_parser("predict", help="detect handles in image files or dataset folders")
    q.add_argument("run", help="detector run directory (or a kept one, e.g. trained/handle_detector)")
    q.add_argument("images", nargs="+", help="image files (PNG, JPEG; the detector's training size) or dataset folders")
    q.add_argument("--score-threshold", type=float, default=0.5, help="report boxes scoring above this (default 0.5)")
    q.add_argument("--draw", metavar="DIR", help="write each image with its detections drawn here")
    q.add_argument("--out", help="write the detections as JSON here")
    p.set_defaults(func=cmd_detect)
