"""``mjx-pih-export``: a training run's checkpoint → params.npz + manifest.json for the runner."""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="mjx-pih-export", description=__doc__)
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--out", required=True, help="export directory to write")
    parser.add_argument("--sensor", default="camera", choices=["camera", "force"])
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--step", type=int, default=None, help="checkpoint (default: latest)")
    which.add_argument("--best", action="store_true",
                       help="the best snapshot (highest training-task success) instead")
    args = parser.parse_args(argv)
    from mjx_pih.export import export_run

    try:
        manifest = export_run(args.run_dir, args.out, args.sensor, args.step, args.best)
    except (FileNotFoundError, ValueError) as err:
        print(f"mjx-pih-export: error: {err}", file=sys.stderr)
        return 2
    print(f"exported {manifest['variant']} ({len(manifest['layers'])} arrays) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
