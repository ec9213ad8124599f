"""`cgtp-synth`: synthetic interactive driving scenes in the Argoverse 1 on-disk format.

Generate:  cgtp-synth --out DIR --scenes N --seed S [--kind K] [--junction-ratio R] [-j N] [--map-size M] [--twins]
Plot:      cgtp-synth --plot SCENE_ID --out DIR --png FILE
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cgtp_data.cli._common import EXIT_FAILURES, EXIT_OK, EXIT_USAGE, setup_logging
from cgtp_data.errors import CgtpError, ConfigError
from cgtp_data.synth.config import KindChoice, SynthConfig
from cgtp_data.synth.road_network import MapSize


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cgtp-synth",
        description="Generate synthetic interactive driving scenes (cut-in, yield, merge, left turn) in the "
        "Argoverse 1 layout: DIR/data/<id>.csv, DIR/map/pruned_argoverse_SYN_10001_vector_map.xml and "
        "DIR/synthetic_scenes.parquet. With --plot, render one scene of DIR as a PNG instead.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        allow_abbrev=False,
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (generate) or folder to read (--plot)")
    p.add_argument("--scenes", type=int, help="number of scenes to generate (required unless --plot)")
    p.add_argument("--seed", type=int, default=0, help="run seed; same seed and arguments give the same bytes")
    p.add_argument("--kind", choices=[k.value for k in KindChoice], default=KindChoice.MIXED.value,
                   help="interaction kind; 'mixed' draws one per scene; the hidden-* kinds decide after the "
                        "observation window (docs/synthetic.md), 'mixed-hidden' draws one of them per scene")
    p.add_argument("--junction-ratio", type=float, default=None,
                   help="fraction of scenes at intersections, in [0, 1] (default 0.5; 1 for left-turn)")
    p.add_argument("-j", "--jobs", type=int, default=1, help="worker processes")
    p.add_argument("--map-size", choices=[m.value for m in MapSize], default=MapSize.SMALL.value,
                   help="road network: 'small' (~900 lane segments) or 'city' (>5000)")
    p.add_argument("--first-id", type=int, default=1, help="scene id of the first scene (ids are consecutive)")
    p.add_argument("--twins", action="store_true",
                   help="hidden-intention kinds only: write every scene twice from the same state up to the last "
                        "observed step, B not going (id first + 2i) and B going (id first + 2i + 1)")
    p.add_argument("--overwrite", action="store_true", help="replace the generated files of a non-empty --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--plot", metavar="SCENE_ID", help="render scene SCENE_ID of --out to --png and exit")
    p.add_argument("--png", type=Path, help="PNG file to write with --plot")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # argparse already printed the usage error
        return int(stop.code) if isinstance(stop.code, int) else EXIT_USAGE
    setup_logging(args.verbose)
    if args.plot is not None:
        return _plot(args)
    if args.png is not None:
        return _usage("--png is only used with --plot")
    if args.scenes is None:
        return _usage("--scenes is required to generate (or use --plot SCENE_ID)")
    cfg = SynthConfig(
        out_dir=args.out,
        num_scenes=args.scenes,
        seed=args.seed,
        kind=KindChoice(args.kind),
        junction_ratio=args.junction_ratio,
        jobs=args.jobs,
        map_size=MapSize(args.map_size),
        overwrite=args.overwrite,
        first_scene_id=args.first_id,
        progress=not args.no_progress and sys.stderr.isatty(),
        twins=args.twins,
    )
    from cgtp_data.synth.generator import generate

    try:
        summary = generate(cfg)
    except ConfigError as err:
        return _usage(str(err))
    except CgtpError as err:
        sys.stderr.write(f"cgtp-synth: {err}\n")
        return EXIT_FAILURES
    print(summary.text())
    return EXIT_FAILURES if summary.failed else EXIT_OK


def _plot(args: argparse.Namespace) -> int:
    if args.png is None:
        return _usage("--plot needs --png FILE")
    if args.scenes is not None:
        return _usage("--scenes cannot be combined with --plot")
    if not args.out.is_dir():
        return _usage(f"--out {args.out} is not a folder written by cgtp-synth")
    from cgtp_data.synth.plot import plot_scene_dir

    try:
        path = plot_scene_dir(args.out, str(args.plot), args.png)
    except CgtpError as err:
        return _usage(str(err))
    print(f"cgtp-synth: wrote {path}")
    return EXIT_OK


def _usage(message: str) -> int:
    sys.stderr.write(f"cgtp-synth: error: {message}\n")
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
