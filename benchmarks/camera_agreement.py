"""How often camera m's signs agree with privileged m, over random cameras, poses and moves.

Draws a random (unknown) camera, a hole within ±4 mm, a peg tip within ±6 mm of it and 0-10 mm
above the plate, and a horizontal move of up to 2 mm per axis; compares the signs of the x/y
terms of camera m and privileged m on axis moves larger than 0.5 mm.

The "images" case does the same with the deployment pipeline: frames rendered by the
simulated robot (classic MuJoCo) and features found by OpenCV (``mjx_pih.deploy.vision``);
``--shapes`` adds other peg / hole scenes (``images_GPGH``: the gear hole).

  python -m benchmarks.camera_agreement --shapes CPSH GPGH GPCS \
      --out benchmarks/results/record/deployment/camera_agreement.json
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import camera as camera_lib
from mjx_pih.env_config import CameraConfig
from mjx_pih.motion import camera_motion_to_hole_axes, motion_to_hole_axes

MM = 1e-3
IMAGE_SHAPES = ("CPSH", "GPGH", "GPCS")
"""Simulated scenes the image case renders: those of CPSH's sizes, which the CPSH-sized moves
and the camera model below assume (``mjx_pih.deploy.shapes``)."""
PEG_HALF, HOLE_HALF, PEG_LEN = 5 * MM, 5.5 * MM, 30 * MM


@functools.partial(jax.jit, static_argnums=(0, 1))
def _signs(config: CameraConfig, n: int, key):
    def one(key):
        k = jax.random.split(key, 7)
        cam = camera_lib.sample_camera(k[0], config)
        hole = jnp.concatenate([jax.random.uniform(k[1], (2,), minval=-4 * MM, maxval=4 * MM),
                                jnp.zeros(1)])
        tip = hole + jnp.concatenate([
            jax.random.uniform(k[2], (2,), minval=-6 * MM, maxval=6 * MM),
            jax.random.uniform(k[3], (1,), minval=0.0, maxval=10 * MM)])
        move = jax.random.uniform(k[4], (3,), minval=-2 * MM, maxval=2 * MM).at[2].set(0.0)
        detect = functools.partial(camera_lib.detect_features, cam=cam, config=config,
                                   peg_yaw=0.0, hole_top=hole, hole_yaw=0.0, peg_half=PEG_HALF,
                                   peg_length=PEG_LEN, hole_half=HOLE_HALF)
        before = detect(k[5], tip=tip)
        after = detect(k[6], tip=tip + move)
        priv = motion_to_hole_axes(tip, tip + move, hole.at[2].set(-10 * MM))
        cam_m = camera_motion_to_hole_axes(before, after, jnp.abs(move[:2]), priv[2])
        return priv[:2], cam_m[:2], jnp.abs(move[:2])

    return jax.vmap(one)(jax.random.split(key, n))


def sign_agreement(config: CameraConfig, n: int = 20000, seed: int = 0) -> dict:
    """Agreement on detected axis moves > 0.5 mm (overall, x, y) and detection coverage."""
    return _agreement(*map(np.asarray, _signs(config, n, jax.random.PRNGKey(seed))))


def _agreement(priv, cam, moved) -> dict:
    """Sign agreement on axis moves > 0.5 mm where camera m has a term, and that coverage."""
    big = moved > 0.5 * MM
    detected = big & (cam != 0)
    agree = detected & (np.sign(priv) == np.sign(cam))
    return {"agreement": float(agree.sum() / detected.sum()),
            "agreement_x": float(agree[:, 0].sum() / detected[:, 0].sum()),
            "agreement_y": float(agree[:, 1].sum() / detected[:, 1].sum()),
            "coverage": float(detected.sum() / big.sum())}


def image_sign_agreement(n: int = 1000, seed: int = 0,
                         config: CameraConfig | None = None, shape: str = "CPSH") -> dict:
    """As ``sign_agreement``, on rendered frames with the OpenCV detector (CPU MuJoCo).

    Also scores the training-time camera model (``mjx_pih.camera``) frame by frame: with the
    rendered frame's own camera, noise and dropout off, does it call the hole detected
    exactly when the OpenCV detector does (``validity_match``), and how often (``model_valid``
    beside ``image_valid``)? The model is CPSH's square peg and hole, so on another shape
    (``IMAGE_SHAPES``: scenes of CPSH's sizes) those two say how far that shape's detection
    departs from the square's, not how well a model of it matches.
    """
    if shape not in IMAGE_SHAPES:
        raise ValueError(f"shape must be one of {IMAGE_SHAPES} (CPSH's sizes), got {shape!r}")
    from mjx_pih.deploy import vision
    from mjx_pih.deploy.camera_m import camera_motion_terms
    from mjx_pih.deploy.sim_robot import SimRobot
    from mjx_pih.env_config import EnvConfig

    config = config or CameraConfig()
    robot = SimRobot(EnvConfig(camera=config), seed=seed, shape=shape)
    detector = vision.detector_for(robot.geometry)
    rng = np.random.default_rng(seed)
    exact = dataclasses.replace(config, pixel_noise_px=0.0, dropout_prob=0.0)
    centre = jnp.array([config.image_width, config.image_height], jnp.float32) / 2

    @jax.jit
    def model_valid(focal, rotation, offset, tip, hole):
        cam = camera_lib.CameraParams(jnp.stack([focal, focal]), centre, rotation, offset)
        return camera_lib.detect_features(jax.random.PRNGKey(0), cam, exact, tip, 0.0, hole,
                                          0.0, PEG_HALF, PEG_LEN, HOLE_HALF).valid

    validity = []  # (image, model) per frame

    def frame(tip, hole):
        robot.place_tip(tip)
        det = vision.detect(robot.grab_image(), tip[2], detector)
        validity.append((det.valid, bool(model_valid(
            jnp.float32(robot.focal), jnp.asarray(robot.camera_rotation, jnp.float32),
            jnp.asarray(robot.camera_offset, jnp.float32), jnp.asarray(tip, jnp.float32),
            jnp.asarray(hole, jnp.float32)))))
        return det

    priv, cam, moved = [], [], []
    for _ in range(n):
        hole = np.array([*rng.uniform(-4, 4, 2) * MM, 0.0])
        robot.reset(hole)  # a new camera each draw
        tip = hole + np.array([*rng.uniform(-6, 6, 2) * MM, rng.uniform(0, 10) * MM])
        move = np.array([*rng.uniform(-2, 2, 2) * MM, 0.0])
        # A peg off the hole on any axis, at either pose, rests on the plate, never less than
        # 0.1 mm above it here (the rendered peg would otherwise cut into the surface).
        off_hole = any(np.any(np.abs(p[:2] - hole[:2]) > HOLE_HALF - PEG_HALF)
                       for p in (tip, tip + move))
        if off_hole and tip[2] < 0.1 * MM:
            tip[2] = 0.1 * MM
        terms = camera_motion_terms(frame(tip, hole), frame(tip + move, hole), tip, tip + move,
                                    -10 * MM)
        priv.append(np.asarray(motion_to_hole_axes(tip, tip + move, hole))[:2])
        cam.append(terms[:2])
        moved.append(np.abs(move[:2]))
    image, model = np.asarray(validity).T
    return {**_agreement(*map(np.asarray, (priv, cam, moved))), "draws": n,
            "image_valid": float(image.mean()), "model_valid": float(model.mean()),
            "validity_match": float((image == model).mean())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=20000)
    parser.add_argument("--image-draws", type=int, default=1000,
                        help="draws of the rendered-image case (0: skip it)")
    parser.add_argument("--shapes", nargs="+", default=["CPSH"], choices=IMAGE_SHAPES,
                        help="simulated robots of the rendered-image case: CPSH's row is "
                             "'images', another shape's 'images_<shape>'")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/camera_agreement.json")
    args = parser.parse_args(argv)
    base = CameraConfig()
    cases = {"default": base}
    cases.update({f"dropout_{p}": dataclasses.replace(base, dropout_prob=p)
                  for p in (0.1, 0.3)})
    cases.update({f"pixel_noise_{s}": dataclasses.replace(base, pixel_noise_px=s)
                  for s in (0.0, 1.0, 2.0)})
    cases["no_occlusion"] = dataclasses.replace(base, occlusion=False)
    if args.image_draws < 0 or args.draws < 1:
        parser.error("--draws must be >= 1 and --image-draws >= 0")
    if len(set(args.shapes)) != len(args.shapes):
        parser.error(f"--shapes names a shape twice: {args.shapes}")
    rows = {name: sign_agreement(cfg, args.draws) for name, cfg in cases.items()}
    for shape in args.shapes if args.image_draws else ():
        rows["images" if shape == "CPSH" else f"images_{shape}"] = image_sign_agreement(
            args.image_draws, shape=shape)
    for name, row in rows.items():
        print(f"{name:16s} agreement {100 * row['agreement']:5.1f}% (x {100 * row['agreement_x']:5.1f}"
              f", y {100 * row['agreement_y']:5.1f})  coverage {100 * row['coverage']:5.1f}%")
    write_result(args.out, {**run_header("camera_agreement", "benchmarks.camera_agreement",
                                         argv, args.commit),
                            "draws": args.draws, "camera_config": dataclasses.asdict(base),
                            "cases": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
