"""Deployment on the simulated robot: success within N steps, camera m from rendered images.

Runs ``mjx-pih-deploy`` (the same code a user runs) on the export's training tasks and on
fresh in-distribution test holes, then records both summaries (each episode's success and
steps among them) with the run's header. CPU only: the robot side has no GPU. If the
test-hole run fails, the training holes' run goes to ``<out>.partial.json`` (``partial``:
true) and a record already at ``--out`` is left untouched.

  python -m benchmarks.deploy_sim EXPORT_DIR --episodes 20 --steps 150 \\
      --out benchmarks/results/deploy_sim.json

``--shape CPSH-L`` runs the same on the second square scene (``mjx_pih.deploy.shapes``).
An OP export runs the sparse-success trajectory procedure (``mjx-pih-deploy``'s default for
it), on any ``--shape`` (it needs no camera); the paper gives it 1,000 steps:

  python -m benchmarks.deploy_sim OP_EXPORT --shape GPGH --steps 1000 \\
      --out benchmarks/results/record/deployment/op_sparse/GPGH_seed0.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih.deploy import cli


def result_of(args, argv, summaries) -> dict:
    """The record of the runs done so far (``partial`` until both task sets ran)."""
    with open(os.path.join(args.export_dir, "manifest.json")) as f:
        manifest = json.load(f)
    first = summaries["train"]
    return {
        **run_header("deploy_sim", "benchmarks.deploy_sim", argv, args.commit),
        "partial": set(summaries) != {"train", "test"},
        "export_manifest": {k: manifest.get(k) for k in
                            ("variant", "sensor", "latent_size", "pearl_config", "commit",
                             "train_success", "test_success")},
        "shape": args.shape,
        "robot_geometry": first["robot_geometry"],
        "motion": first["motion"],
        "missed_m": first["missed_m"],
        "success_test": first["success_test"],
        "success_rate": {k: v["success_rate"] for k, v in summaries.items()},
        "summaries": summaries,
    }


def partial_path(out: str) -> str:
    """Where a run cut short keeps what it measured: beside ``out``, never over it."""
    stem, ext = os.path.splitext(out)
    return f"{stem}.partial{ext or '.json'}"


def keep_partial(args, argv, summaries) -> None:
    """The training holes' run of a run whose test-hole run failed, marked partial, in
    ``partial_path(--out)``: a complete record at ``--out`` is left as it was."""
    if summaries:
        path = partial_path(args.out)
        write_result(path, result_of(args, argv, summaries))
        print(f"the test-hole run failed: the training holes' run is in {path}",
              file=sys.stderr)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("export_dir")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--mode", choices=["single", "trajectory"], default=None,
                        help="default: mjx-pih-deploy's (single; trajectory for an OP export)")
    parser.add_argument("--prior-segment", type=int, default=None, metavar="K",
                        help="--mode trajectory: a new z ~ prior every K moves of the first "
                             "trajectory (mjx-pih-deploy's --prior-segment)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--privileged-m", action="store_true",
                        help="diagnosis: m from the true hole instead of the camera")
    parser.add_argument("--missed-m", choices=["auto", "zero", "skip"], default="auto",
                        help="camera m with a feature missed: 0 terms, or kept out of the context "
                             "(auto: zero for camera-m agents, else skip)")
    parser.add_argument("--shape", default="CPSH",
                        help="the simulated robot's peg and hole (mjx_pih.deploy.shapes: CPSH, "
                             "CPSH-L, GPGH, GPCS)")
    parser.add_argument("--allow-unsigned", action="store_true",
                        help="run an export of a format before manifests were signed")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/deploy_sim.json")
    args = parser.parse_args(argv)
    summaries = {}
    with tempfile.TemporaryDirectory() as tmp:
        for which in ("train", "test"):
            path = os.path.join(tmp, f"{which}.json")
            try:
                rc = cli.main([args.export_dir, "--tasks", which, "--episodes",
                               str(args.episodes), "--steps", str(args.steps),
                               "--seed", str(args.seed), "--shape", args.shape,
                               "--quiet", "--out", path]
                              + (["--mode", args.mode] if args.mode else [])
                              + (["--prior-segment", str(args.prior_segment)]
                                 if args.prior_segment is not None else [])
                              # camera m only: an OP export refuses a --missed-m of its own
                              + (["--missed-m", args.missed_m] if args.missed_m != "auto"
                                 else [])
                              + (["--privileged-m"] if args.privileged_m else [])
                              + (["--allow-unsigned"] if args.allow_unsigned else []))
            except BaseException:
                keep_partial(args, argv, summaries)
                raise
            if rc != 0:
                keep_partial(args, argv, summaries)
                return rc
            with open(path) as f:
                summaries[which] = json.load(f)
    result = result_of(args, argv, summaries)
    rates = result["success_rate"]
    print(f"{args.shape}: success within {args.steps} steps: train {rates['train']:.0%}, "
          f"test {rates['test']:.0%}")
    write_result(args.out, result)
    if os.path.exists(partial_path(args.out)):  # an earlier cut run's, now superseded
        os.remove(partial_path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
