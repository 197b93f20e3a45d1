"""``mjx-pih-export``: a training run's checkpoint → params.npz + manifest.json for the runner.

``--sign DIR`` instead rewrites an export of an older, unsigned format in the signed one,
after checking every field and array (the weights are kept bit for bit)."""

from __future__ import annotations

import argparse
import sys


def parse_args(argv=None) -> argparse.Namespace:
    """The checked arguments: the run's config readable, the output writable (before work)."""
    from mjx_pih.cli_args import bounded_int, parse_arguments
    from mjx_pih.deploy import export_format

    parser = argparse.ArgumentParser(prog="mjx-pih-export", description=__doc__)
    parser.add_argument("--run-dir")
    parser.add_argument("--out", help="export directory to write")
    parser.add_argument("--sign", metavar="EXPORT_DIR",
                        help="sign an unsigned (older format) export in place; no --run-dir")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing export at --out (in one step)")
    parser.add_argument("--sensor", default="camera", choices=list(export_format.SENSORS),
                        help="camera: the run's m encoder; force is refused here (a run holds "
                             "no F/T encoder: distil one, mjx_pih.pearl.distill)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--step", type=bounded_int(0, 2**62), default=None,
                       help="checkpoint (default: latest)")
    which.add_argument("--best", action="store_true",
                       help="the best snapshot (by the run's selection score, training "
                            "tasks only) instead")
    parser.add_argument("--instance", type=bounded_int(0, 2**31), default=None,
                        help="which instance of a batch run (mjx-pih-train --seeds N): "
                             "0 … N-1 (the first group's seeds, then the next group's)")
    args = parse_arguments(parser, argv)
    if args.sign is not None:
        if args.run_dir is not None or args.out is not None:
            parser.error("--sign takes no --run-dir or --out")
        return args
    if args.run_dir is None or args.out is None:
        parser.error("--run-dir and --out are required (or --sign EXPORT_DIR)")
    if args.sensor == "force":
        from mjx_pih.export import NO_FORCE_ENCODER

        parser.error(f"--sensor force: {NO_FORCE_ENCODER}")
    try:
        export_format.check_destination(args.out, overwrite=args.force)
    except export_format.ExportError as err:
        parser.error(f"--out: {err}")
    from mjx_pih.export import load_run_configs

    try:
        load_run_configs(args.run_dir)
    except ValueError as err:
        parser.error(f"--run-dir: {err}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.sign is not None:
        from mjx_pih.deploy import export_format

        try:
            manifest = export_format.sign_unsigned(args.sign)
        except export_format.ExportError as err:
            print(f"mjx-pih-export: error: {err}", file=sys.stderr)
            return 2
        print(f"signed {args.sign} (format {manifest['signed_from_version']} → "
              f"{manifest['format_version']})")
        return 0
    from mjx_pih.export import export_run

    try:
        manifest = export_run(args.run_dir, args.out, args.sensor, args.step, args.best,
                              overwrite=args.force, instance=args.instance)
    except (FileNotFoundError, ValueError) as err:
        print(f"mjx-pih-export: error: {err}", file=sys.stderr)
        return 2
    print(f"exported {manifest['variant']} ({len(manifest['layers'])} arrays) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
