"""Adversarial battery of the export loader: generated bad manifests and bad array files.

Every case goes through ``mjx-pih-deploy`` on a recording fake robot. A bad export must be a
clean refusal (exit 2, a message, no traceback, no robot made); an edit the loader accepts
(a tighter box, say) must still move the robot only within the trained step bound and the
box over the plate. NumPy only at run time; the valid exports are built once per module.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
import zipfile

import numpy as np
import pytest
from _adversarial import (
    MISSING,
    assert_moves_within,
    assert_refused,
    deploy,
    leaf_paths,
    make_export,
    mutate,
    sign,
    write_variant,
)
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mjx_pih.deploy import export_format as ef
from mjx_pih.deploy.runner import PearlPolicy


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """{variant: (dir, manifest)} of valid signed exports."""
    root = tmp_path_factory.mktemp("valid")
    return {v: (str(root / v), make_export(str(root / v), v)) for v in ("position",
                                                                        "orientation")}


def test_the_valid_exports_deploy_and_move_the_robot(exports):
    """The control: the battery's refusals are not a robot that never moves anyway."""
    for out, manifest in exports.values():
        rc, err, robots = deploy(out, steps=3)
        assert rc == 0, err
        assert len(robots) == 1 and len(robots[0].moves) >= 3
        assert_moves_within(robots, manifest["step_bound"], manifest["workspace_low"],
                            manifest["workspace_high"])


VALUES = {"missing": MISSING, "null": None, "string": "2", "list": [1.0], "object": {"a": 1},
          "bool": True, "nan": math.nan, "inf": math.inf, "-inf": -math.inf, "huge": 1e300,
          "huge_int": 10**30, "negative": -1.0, "zero": 0}
TOP = ("format_version", "variant", "sensor", "latent_size", "obs_size", "action_size",
       "obs_scale", "signal_scale", "step_bound", "workspace_low", "workspace_high",
       "episode_length", "pearl_config", "env_config", "layers", "train_tasks",
       "manifest_sha256")
ELEMENTS = tuple((name, i) for name in ("step_bound", "workspace_low", "workspace_high",
                                        "obs_scale") for i in range(4)) + (("train_tasks", 0),)
ENV_FIELDS = tuple(("env_config", k) for k in (
    "max_step_mm", "max_yaw_step_deg", "max_offset_mm", "plate_margin_mm", "start_height_mm",
    "hole_depth_mm", "episode_length", "substeps_per_phase", "timestep", "variant", "camera",
    "solver_iterations"))
NESTED = ENV_FIELDS + tuple(("pearl_config", k) for k in (
    "variant", "latent_size", "motion_source", "obs_scaling")) + (
    ("layers", 0), ("layers", 0, "name"), ("layers", 0, "shape"), ("layers", 0, "sha256"))
PATHS = tuple((p,) for p in TOP) + ELEMENTS + NESTED


def check_edit(exports, tmp_path, variant: str, path: tuple, value) -> str:
    """Deploy the export with one field edited, unsigned and re-signed; returns the outcome.

    Unsigned, every edit is refused (the checksum). Re-signed, it is refused, or accepted
    and then the robot moves within the original limits."""
    src, manifest = exports[variant]
    edited = mutate(manifest, path, value)
    bad = write_variant(src, str(tmp_path / "unsigned"), edited)
    assert_refused(*deploy(bad))
    resigned = sign(edited) if path != ("manifest_sha256",) else edited
    bad = write_variant(src, str(tmp_path / "resigned"), resigned)
    rc, err, robots = deploy(bad)
    if rc == 2:
        assert_refused(rc, err, robots)
        return "refused"
    assert rc == 0, err
    assert_moves_within(robots, manifest["step_bound"], manifest["workspace_low"],
                        manifest["workspace_high"])
    return "accepted within the limits"


@pytest.mark.parametrize("value", list(VALUES), ids=list(VALUES))
@pytest.mark.parametrize("path", PATHS, ids=[".".join(map(str, p)) for p in PATHS])
def test_manifest_field_edits(exports, tmp_path, path, value):
    """Each field of a valid manifest (orientation: 4-d limits) set to a bad value."""
    outcome = check_edit(exports, tmp_path, "orientation", path, VALUES[value])
    # Values no field of these may take: the loader must refuse them, naming the field.
    if value in ("null", "string", "object", "nan", "inf", "-inf", "huge", "huge_int") \
            and path[0] not in ("train_tasks", "manifest_sha256", "layers") and path != (
                "env_config", "camera"):
        assert outcome == "refused"
        src, manifest = exports["orientation"]
        bad = write_variant(src, str(tmp_path / "named"), sign(mutate(manifest, path,
                                                                      VALUES[value])))
        with pytest.raises(ef.ExportError) as info:
            ef.read(bad)
        leaf = str(path[-1]) if isinstance(path[-1], str) else str(path[0])
        assert leaf in str(info.value) or path[0] in str(info.value), str(info.value)


# The robot's limits edited to plausible, wrong numbers: more than the trained step, a box
# beyond the plate, an inverted or empty box, a peg start outside the box.
LIMIT_EDITS = {
    "step 1 m": (("step_bound", 0), 1.0), "step 2.1 mm": (("step_bound", 1), 0.0021),
    "yaw step 10 deg": (("step_bound", 3), math.radians(10)),
    "box 10 m": (("workspace_high", 0), 10.0), "box -10 m": (("workspace_low", 1), -10.0),
    "box below the floor": (("workspace_low", 2), -0.05),
    "box 1 m high": (("workspace_high", 2), 1.0), "yaw box 90 deg": (("workspace_high", 3), 1.6),
    "inverted box": (("workspace_low", 0), 0.07),
    "box without the start": (("workspace_high", 2), 0.005),
    "empty box": (("workspace_high", 0), -0.06),
    "env step 1 m": (("env_config", "max_step_mm"), 1000.0),
    "env substeps 1e9": (("env_config", "substeps_per_phase"), 10**9),
    "env episode 0": (("env_config", "episode_length"), 0),
    "episode 0": (("episode_length",), 0), "episode -5": (("episode_length",), -5),
    "obs scale 0": (("obs_scale", 0), 0.0), "obs scale x2": (("obs_scale", 3), 57.3),
    "signal scale 0": (("signal_scale",), 0.0),
    "variant XX": (("variant",), "XX"), "sensor lidar": (("sensor",), "lidar"),
    "pearl variant OP": (("pearl_config", "variant"), "OP"),
    "latent 3": (("latent_size",), 3), "obs size 3": (("obs_size",), 3),
    "task off the plate": (("train_tasks", 0, 0), 0.2),
    "plate 10 m": (("env_config", "max_offset_mm"), 10_000.0),
    "upgraded marker": (("upgraded_from_version",), 1),
    "trained without context": (("pearl_config", "use_context"), False),
}


@pytest.mark.parametrize("name", list(LIMIT_EDITS))
def test_limit_edits_are_refused_even_when_re_signed(exports, tmp_path, name):
    path, value = LIMIT_EDITS[name]
    assert check_edit(exports, tmp_path, "orientation", path, value) == "refused"


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**40, 10**40)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=3)
    | st.dictionaries(st.text(max_size=5), children, max_size=3),
    max_leaves=6)
FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.mark.parametrize("variant", ["position", "orientation"])
@FUZZ
@given(data=st.data())
def test_fuzzed_manifest_edits(exports, tmp_path_factory, variant, data):
    """A random entry of the manifest (any depth) replaced by random JSON, or removed."""
    paths = sorted(leaf_paths(exports[variant][1]), key=repr)
    path = data.draw(st.sampled_from(paths), label="path")
    value = data.draw(st.just(MISSING) | JSON, label="value")
    manifest = exports[variant][1]
    # an entry replaced by its own value is no edit (the manifest's JSON is unchanged)
    assume(json.dumps(mutate(manifest, path, value), sort_keys=True)
           != json.dumps(manifest, sort_keys=True))
    check_edit(exports, tmp_path_factory.mktemp("fuzz"), variant, path, value)


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=JSON)
def test_manifest_that_is_not_an_export(exports, tmp_path_factory, value):
    """A manifest that is any JSON value but an object with the export's fields."""
    src = exports["position"][0]
    bad = write_variant(src, str(tmp_path_factory.mktemp("json") / "bad"), value)
    assert_refused(*deploy(bad))


@pytest.mark.parametrize("text", ["", "{", "[]", "null", "42", '"export"', "[1, 2]",
                                  "[" * 100_000 + "]" * 100_000, "\udcff"],
                         ids=["empty", "truncated", "list", "null", "number", "string",
                              "pair", "deep", "not-utf8"])
def test_manifest_text_that_is_not_an_object(exports, tmp_path, text):
    src = exports["position"][0]
    bad = str(tmp_path / "bad")
    os.makedirs(bad)
    shutil.copy(os.path.join(src, ef.PARAMS_FILE), bad)
    with open(os.path.join(bad, ef.MANIFEST_FILE), "w", errors="surrogateescape") as f:
        f.write(text)
    assert_refused(*deploy(bad), "manifest")


# --- the array file ----------------------------------------------------------------------
def _rewrite_arrays(src, dst, change, resign=True, compressed=False):
    """Copy of ``src`` whose arrays are ``change(arrays)``, its manifest listing them."""
    arrays = dict(np.load(os.path.join(src, ef.PARAMS_FILE)))
    with open(os.path.join(src, ef.MANIFEST_FILE)) as f:
        manifest = json.load(f)
    arrays = change(arrays)
    os.makedirs(dst)
    (np.savez_compressed if compressed else np.savez)(os.path.join(dst, ef.PARAMS_FILE),
                                                      **arrays)
    if resign:  # the manifest describes the new arrays exactly: only the format refuses them
        layers = [{"name": k, "shape": list(np.shape(v)), "sha256": ef.sha256(np.asarray(v))}
                  for k, v in sorted(arrays.items())]
        manifest = sign(dict(manifest, layers=layers))
    with open(os.path.join(dst, ef.MANIFEST_FILE), "w") as f:
        json.dump(manifest, f)
    return dst


KERNEL = "policy/params/MLP_0/Dense_0/kernel"
ARRAY_EDITS = {
    **{f"dtype {d}": (lambda a, d=d: {**a, KERNEL: a[KERNEL].astype(d)}, "float32")
       for d in ("bool", "int8", "int32", "float16", "float64", "complex64", ">f4")},
    "object array": (lambda a: {**a, KERNEL: np.array([{"x": 1}] * 3, dtype=object)}, ""),
    "transposed": (lambda a: {**a, KERNEL: np.ascontiguousarray(a[KERNEL].T)}, ""),
    "3-d": (lambda a: {**a, KERNEL: a[KERNEL][None]}, "shape"),
    "scalar": (lambda a: {**a, KERNEL: np.float32(1.0)}, "shape"),
    "missing layer": (lambda a: {k: v for k, v in a.items() if k != KERNEL}, ""),
    "extra layer": (lambda a: {**a, "policy/params/MLP_0/Dense_9/kernel":
                               np.ones((8, 8), np.float32)}, ""),
    "foreign name": (lambda a: {**a, "critic/q": np.ones(3, np.float32)}, "layers"),
    "nan weight": (lambda a: {**a, KERNEL: a[KERNEL] * np.float32(np.nan)}, "NaN"),
    "inf weight": (lambda a: {**a, KERNEL: a[KERNEL] + np.float32(np.inf)}, "inf"),
}


@pytest.mark.parametrize("name", list(ARRAY_EDITS))
def test_bad_arrays_are_refused(exports, tmp_path, name):
    change, word = ARRAY_EDITS[name]
    bad = _rewrite_arrays(exports["position"][0], str(tmp_path / "bad"), change)
    assert_refused(*deploy(bad), word)
    unsigned = _rewrite_arrays(exports["position"][0], str(tmp_path / "unsigned"), change,
                               resign=False)
    assert_refused(*deploy(unsigned))


def test_tampered_weights_are_refused(exports, tmp_path):
    bad = _rewrite_arrays(exports["position"][0], str(tmp_path / "bad"),
                          lambda a: {**a, KERNEL: a[KERNEL] + np.float32(1e-3)}, resign=False)
    assert_refused(*deploy(bad), "checksum")


def test_zip_bomb_is_refused_before_decompressing(exports, tmp_path):
    """A listed name holding 64 MiB of zeros (a 64 KiB file): refused from the zip directory."""
    bomb = np.zeros((4096, 4096), np.float32)
    bad = _rewrite_arrays(exports["position"][0], str(tmp_path / "bomb"),
                          lambda a: {**a, KERNEL: bomb}, resign=False, compressed=True)
    assert os.path.getsize(os.path.join(bad, ef.PARAMS_FILE)) < 1 << 20
    import tracemalloc

    tracemalloc.start()
    try:
        assert_refused(*deploy(bad), "decompress")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20  # nothing near the 64 MiB was unpacked


def test_forged_zip_sizes_are_refused(exports, tmp_path):
    """A zip whose directory understates an entry's size: the read stops at the stated size."""
    src = exports["position"][0]
    bad = str(tmp_path / "forged")
    shutil.copytree(src, bad)
    path = os.path.join(bad, ef.PARAMS_FILE)
    data = bytearray(pathlib.Path(path).read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(KERNEL + ".npy")
    # The entry's central-directory record: signature, its uncompressed size at +24, its
    # name at +46.
    name = (KERNEL + ".npy").encode()
    at = next(i for i in range(len(data)) if data[i:i + 4] == b"PK\x01\x02"
              and data[i + 46:i + 46 + len(name)] == name)
    data[at + 24:at + 28] = (info.file_size // 2).to_bytes(4, "little")
    pathlib.Path(path).write_bytes(bytes(data))
    assert_refused(*deploy(bad))


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99])
def test_truncated_array_file(exports, tmp_path, fraction):
    bad = str(tmp_path / "cut")
    shutil.copytree(exports["position"][0], bad)
    path = os.path.join(bad, ef.PARAMS_FILE)
    data = pathlib.Path(path).read_bytes()
    pathlib.Path(path).write_bytes(data[:int(len(data) * fraction)])
    assert_refused(*deploy(bad))


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0, 1, exclude_max=True), byte=st.integers(1, 255))
def test_flipped_byte_in_array_file(exports, tmp_path_factory, where, byte):
    """One byte anywhere in params.npz xor-ed: headers, data or zip directory."""
    bad = str(tmp_path_factory.mktemp("flip") / "bad")
    shutil.copytree(exports["position"][0], bad)
    path = os.path.join(bad, ef.PARAMS_FILE)
    data = bytearray(pathlib.Path(path).read_bytes())
    data[int(where * len(data))] ^= byte
    pathlib.Path(path).write_bytes(bytes(data))
    rc, err, robots = deploy(bad)
    if rc == 0:  # only a flip in bytes no reader uses (zip comment, padding) may pass
        np.testing.assert_array_equal(
            np.concatenate([v.ravel() for v in ef.read(bad)[0].values()]),
            np.concatenate([v.ravel() for v in ef.read(exports["position"][0])[0].values()]))
    else:
        assert_refused(rc, err, robots)


@pytest.mark.parametrize("which", [ef.PARAMS_FILE, ef.MANIFEST_FILE])
def test_symlinked_files_are_refused(exports, tmp_path, which):
    src = exports["position"][0]
    bad = str(tmp_path / "linked")
    shutil.copytree(src, bad)
    os.remove(os.path.join(bad, which))
    os.symlink(os.path.join(src, which), os.path.join(bad, which))
    assert_refused(*deploy(bad), "symbolic link")


@pytest.mark.parametrize("how", ["no dir", "empty dir", "no manifest", "no params",
                                 "manifest is a dir", "params is a dir", "huge manifest",
                                 "dir is a file"])
def test_missing_or_odd_files(exports, tmp_path, how):
    src = exports["position"][0]
    bad = str(tmp_path / "odd")
    if how == "dir is a file":
        open(bad, "w").close()
    elif how != "no dir":
        shutil.copytree(src, bad) if how != "empty dir" else os.makedirs(bad)
    for name in (ef.MANIFEST_FILE, ef.PARAMS_FILE):
        target = os.path.join(bad, name)
        if (how == "no manifest" and name == ef.MANIFEST_FILE) or (
                how == "no params" and name == ef.PARAMS_FILE):
            os.remove(target)
        if how == f"{'manifest' if name == ef.MANIFEST_FILE else 'params'} is a dir":
            os.remove(target)
            os.makedirs(target)
    if how == "huge manifest":  # sparse: refused from its size, never read
        with open(os.path.join(bad, ef.MANIFEST_FILE), "r+") as f:
            f.truncate(ef.MAX_MANIFEST_BYTES + 1)
    assert_refused(*deploy(bad))


def test_unsigned_exports_need_to_be_allowed(exports, tmp_path):
    """Formats 1 and 2 (no manifest checksum): refused, unless allowed; then still checked."""
    src, manifest = exports["position"]
    for version in ef.UNSIGNED_VERSIONS:
        old = {k: v for k, v in manifest.items() if k != ef.CHECKSUM_FIELD}
        old["format_version"] = version
        if version == 1:
            old["obs_scale"] = old["obs_scale"][0]
        ok = write_variant(src, str(tmp_path / f"v{version}"), old)
        assert_refused(*deploy(ok), "signed")
        rc, err, robots = deploy(ok, "--allow-unsigned")
        assert rc == 0 and "unsigned" in err, err
        assert_moves_within(robots, manifest["step_bound"], manifest["workspace_low"],
                            manifest["workspace_high"])
        bad = write_variant(src, str(tmp_path / f"v{version}bad"),
                            mutate(old, ("step_bound", 0), 1.0))
        assert_refused(*deploy(bad, "--allow-unsigned"), "step_bound")


def test_policy_built_from_an_unchecked_manifest_is_refused(exports):
    """PearlPolicy validates a manifest handed to it directly, not only one read from disk."""
    src, manifest = exports["position"]
    arrays, _ = ef.read(src)
    with pytest.raises(ef.ExportError, match="step_bound"):
        PearlPolicy(arrays, mutate(manifest, ("step_bound", 0), math.nan))
    for version in (1, 99, True):  # an old layout is upgraded by read, never taken as it is
        with pytest.raises(ef.ExportError, match="format_version"):
            PearlPolicy(arrays, mutate(manifest, ("format_version",), version))


def test_constants_match_the_trainer():
    """The runner's copies of the trainer's names (it may not import jax) are the same."""
    from mjx_pih.pearl import config, context

    assert ef.VARIANTS == context.VARIANTS
    assert ef.MOTION_SOURCES == config.MOTION_SOURCES
    assert ef.OBS_SCALINGS == config.OBS_SCALINGS


def test_finite_but_huge_weights_never_move_the_robot_out_of_bounds(exports, tmp_path):
    """Weights near float32's maximum (a well-formed export, so it loads) overflow the
    forward pass; the actions saturate or turn NaN, and the robot moves within its limits
    or is stopped."""
    src, manifest = exports["position"]
    huge = _rewrite_arrays(src, str(tmp_path / "huge"),
                           lambda a: {k: np.where(v >= 0, 3e38, -3e38).astype(np.float32)
                                      for k, v in a.items()})
    rc, err, robots = deploy(huge, episodes=2, steps=3)
    assert rc == 0, err
    assert_moves_within(robots, manifest["step_bound"], manifest["workspace_low"],
                        manifest["workspace_high"])
