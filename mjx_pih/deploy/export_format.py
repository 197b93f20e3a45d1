"""The export format: ``params.npz`` (plain float32 arrays, no pickle) + ``manifest.json``.

An export is one signed whole: the manifest lists every array's shape and checksum, and its
``manifest_sha256`` is a SHA-256 over the canonical JSON of all its other fields (limits,
configs, the layer checksums), so no field can change unnoticed. Reading validates every
field the runner or the robot uses against a schema and against the physics of the
env_config it was trained with before any array is decompressed, and every array's zip
entry against its declared size before it is read. Writing is atomic: the export is built in
a temporary directory beside the target and renamed into place, so a kill leaves the old
export or the new one.

Shared by the exporter (which uses JAX) and the NumPy runner (which must not); numpy only.
"""

from __future__ import annotations

import ctypes
import dataclasses
import glob
import hashlib
import json
import math
import os
import re
import shutil
import tempfile
import zipfile
import zlib

import numpy as np

from mjx_pih.env_config import EnvConfig
from mjx_pih.force_torque import FT_SIZE

# 1: one obs_scale for all dimensions; 2: obs_scale per observation dimension;
# 3: as 2, with the manifest signed (manifest_sha256).
FORMAT_VERSION = 3
UNSIGNED_VERSIONS = (1, 2)  # read only when allowed (simulation), upgraded on read
UPGRADED_FIELD = "upgraded_from_version"  # set by the reader on unsigned manifests only
PARAMS_FILE = "params.npz"
MANIFEST_FILE = "manifest.json"
CHECKSUM_FIELD = "manifest_sha256"
NETWORKS = ("encoder", "policy")  # what the runner needs (the Q networks are not exported)
VARIANTS = ("OP", "MP", "MR")  # as mjx_pih.pearl.context (which imports jax)
SENSORS = ("camera", "force")
# A force export's encoder is the distilled F/T encoder, on c = (o, a, o′, f · force_scale).
FORCE_SCALE_FIELD = "force_scale"
MOTION_SOURCES = ("privileged", "camera")  # as mjx_pih.pearl.config
OBS_SCALINGS = ("per_dim", "uniform")  # as mjx_pih.pearl.config
MM = 1e-3

# Hard ceilings, far above any config this project trains with (2 mm, 2°, ±60 mm): a
# manifest that passes its own consistency checks still cannot command more than these.
MAX_STEP_MM = 10.0
MAX_YAW_STEP_DEG = 10.0
MAX_REACH_MM = 250.0  # |x|, |y| of the workspace and of the plate
MAX_HEIGHT_MM = 250.0  # |z| of the workspace
MAX_SUBSTEPS = 1000  # physics steps per phase of a simulated move
MAX_EPISODE_LENGTH = 100_000
MAX_LATENT = 1024
MAX_LAYERS = 256
MAX_ELEMENTS = 64 * 2**20  # float32 weights over all arrays (256 MiB)
MAX_MANIFEST_BYTES = 32 * 2**20
MAX_TRAIN_TASKS = 100_000
NPY_HEADER_BYTES = 4096  # the .npy magic + header numpy writes is 128 bytes; generous
LAYER_NAME = re.compile(r"^(encoder|policy)(/[A-Za-z0-9_]+)+$")
HEX64 = re.compile(r"^[0-9a-f]{64}$")
REQUIRED = ("format_version", "variant", "sensor", "latent_size", "obs_size", "action_size",
            "obs_scale", "signal_scale", "step_bound", "workspace_low", "workspace_high",
            "episode_length", "pearl_config", "env_config", "layers")


class ExportError(ValueError):
    """An export directory that the runner refuses to load (the robot is not moved)."""


def sha256(array: np.ndarray) -> str:
    """Checksum of one array: dtype, shape and bytes."""
    array = np.ascontiguousarray(array)
    h = hashlib.sha256()
    h.update(str(array.dtype).encode() + str(array.shape).encode())
    h.update(array.tobytes())
    return h.hexdigest()


def manifest_digest(manifest: dict) -> str:
    """SHA-256 of the canonical JSON of every field but the checksum itself."""
    body = {k: v for k, v in manifest.items() if k != CHECKSUM_FIELD}
    try:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    except (TypeError, ValueError) as err:
        raise ExportError(f"manifest is not plain JSON: {err}") from None
    return hashlib.sha256(text.encode()).hexdigest()


# --- field checks ------------------------------------------------------------------------
def _show(value, limit: int = 80) -> str:
    """repr of a bad value, cut short (a message must not carry a megabyte of JSON)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def _number(value, name: str, low=None, high=None, low_open: bool = False,
            integer: bool = False):
    """``value`` as a finite number in [low, high] (``(low, high]`` with ``low_open``)."""
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds):
        raise ExportError(f"manifest field {name} must be {'an integer' if integer else 'a number'}"
                          f", got {_show(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ExportError(f"manifest field {name} must be finite, got {_show(value)}")
    # Written as "not inside" so that nothing odd passes (ints of any size compare exactly).
    if low is not None and not (value > low if low_open else value >= low):
        raise ExportError(f"manifest field {name} must be {'>' if low_open else '>='} {low}, "
                          f"got {_show(value)}")
    if high is not None and not value <= high:
        raise ExportError(f"manifest field {name} must be <= {high}, got {_show(value)}")
    return value


def _vector(value, name: str, size: int) -> np.ndarray:
    """``value`` as a list of ``size`` finite numbers."""
    if not isinstance(value, list) or len(value) != size:
        raise ExportError(f"manifest field {name} must be a list of {size} numbers, got "
                          f"{_show(value)}")
    return np.array([_number(v, f"{name}[{i}]", -1e9, 1e9) for i, v in enumerate(value)],
                    np.float64)


def _choice(value, name: str, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ExportError(f"manifest field {name} must be one of {choices}, got {_show(value)}")
    return value


def _config_fields(cls, fields, name: str) -> dict:
    """Check a dataclass config's JSON fields against the types of its defaults."""
    if not isinstance(fields, dict):
        raise ExportError(f"manifest field {name} must be an object, got {_show(fields)}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - set(known))
    if unknown:
        raise ExportError(f"manifest field {name} has unknown keys {unknown}")
    defaults = cls()
    for key, value in fields.items():
        default = getattr(defaults, key)
        where = f"{name}.{key}"
        if dataclasses.is_dataclass(default):
            _config_fields(type(default), value, where)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ExportError(f"manifest field {where} must be true or false, got "
                                  f"{_show(value)}")
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise ExportError(f"manifest field {where} must be a string, got {_show(value)}")
        elif isinstance(default, tuple):
            _vector(value, where, len(default))
        else:
            _number(value, where, -1e9, 1e9, integer=isinstance(default, int))
    return fields


def env_config_from(fields, name: str = "env_config") -> EnvConfig:
    """The EnvConfig of a manifest, checked field by field and against the hard ceilings."""
    _config_fields(EnvConfig, fields, name)
    try:
        env = EnvConfig.from_dict(fields)
    except (TypeError, ValueError) as err:
        raise ExportError(f"manifest field {name} is not a valid env config: {err}") from None
    ceilings = {"max_step_mm": MAX_STEP_MM, "max_yaw_step_deg": MAX_YAW_STEP_DEG,
                "start_height_mm": MAX_HEIGHT_MM / 3, "hole_depth_mm": MAX_HEIGHT_MM,
                "peg_size_mm": MAX_REACH_MM, "yaw_motion_scale": 1.0,
                "substeps_per_phase": MAX_SUBSTEPS, "episode_length": MAX_EPISODE_LENGTH}
    for key, ceiling in ceilings.items():
        _number(getattr(env, key), f"{name}.{key}", 0, ceiling, low_open=True)
    for key in ("solver_iterations", "ls_iterations"):  # each physics step runs up to these
        _number(getattr(env, key), f"{name}.{key}", 1, 1000, integer=True)
    for key in ("image_width", "image_height"):
        _number(getattr(env.camera, key), f"{name}.camera.{key}", 1, 8192, integer=True)
    _number(env.plate_half_extent_mm, f"{name} plate half extent ((max_offset_mm + "
            "peg_size_mm / 2) · plate_turn + plate_margin_mm)", 0, MAX_REACH_MM, low_open=True)
    return env


def trained_step_bound(env: EnvConfig) -> np.ndarray:
    """The action bound the agent was trained with: metres per axis, radians for yaw."""
    bound = [env.max_step_mm * MM] * 3
    if env.orientation:
        bound.append(math.radians(env.max_yaw_step_deg))
    return np.array(bound)


def workspace(env: EnvConfig) -> tuple[list[float], list[float]]:
    """Box the peg tip may occupy: over the plate, from the hole floor to 3× the start height."""
    reach = (env.max_offset_mm + env.plate_margin_mm) * MM
    # 1 mm below the hole floor: the floor stop is a soft joint limit the tip can touch past.
    low = [-reach, -reach, -(env.hole_depth_mm + 1.0) * MM]
    high = [reach, reach, 3 * env.start_height_mm * MM]
    if env.orientation:
        low.append(-math.pi / 4)
        high.append(math.pi / 4)
    return low, high


def _check_layers(layers) -> dict[str, tuple[int, ...]]:
    """{name: shape} of the manifest's ``layers`` list, every entry checked."""
    if not isinstance(layers, list) or not 1 <= len(layers) <= MAX_LAYERS:
        raise ExportError(f"manifest field layers must be a list of 1 to {MAX_LAYERS} entries, "
                          f"got {type(layers).__name__}"
                          + (f" of {len(layers)}" if isinstance(layers, list) else ""))
    shapes: dict[str, tuple[int, ...]] = {}
    total = 0
    for i, layer in enumerate(layers):
        where = f"layers[{i}]"
        if not isinstance(layer, dict) or set(layer) != {"name", "shape", "sha256"}:
            raise ExportError(f"manifest field {where} must be an object with exactly name, "
                              f"shape and sha256, got {_show(layer)}")
        name, shape, digest = layer["name"], layer["shape"], layer["sha256"]
        if not isinstance(name, str) or not LAYER_NAME.match(name):
            raise ExportError(f"manifest field {where}.name must name an encoder or policy "
                              f"array, got {_show(name)}")
        if name in shapes:
            raise ExportError(f"manifest field {where}.name {_show(name)} is listed twice")
        if not isinstance(shape, list) or not 1 <= len(shape) <= 2:
            raise ExportError(f"manifest field {where}.shape must be a list of 1 or 2 sizes, "
                              f"got {_show(shape)}")
        for j, size in enumerate(shape):
            _number(size, f"{where}.shape[{j}]", 1, MAX_ELEMENTS, integer=True)
        if not isinstance(digest, str) or not HEX64.match(digest):
            raise ExportError(f"manifest field {where}.sha256 must be 64 hex digits, got "
                              f"{_show(digest)}")
        total += math.prod(shape)
        if total > MAX_ELEMENTS:
            raise ExportError(f"manifest field layers declares more than {MAX_ELEMENTS} weights")
        shapes[name] = tuple(shape)
    return shapes


def input_scales(env: EnvConfig, obs_scaling: str) -> tuple[np.ndarray, float]:
    """What the trainer multiplied o (per dimension) and the context signal by.

    NumPy twin of ``mjx_pih.pearl.train.input_scales``: 'per_dim' divides each observation
    dimension by its own action step, 'uniform' every one by the position step."""
    unit = np.float32(env.max_step_mm * MM)
    units = np.asarray(env.obs_units, np.float32)
    if obs_scaling == "uniform":
        units = np.full_like(units, unit)
    return (1.0 / units).astype(np.float64), float(1.0 / unit)


def force_scale(env: EnvConfig) -> np.ndarray:
    """What f (force N, torque N·m) is multiplied by before the F/T encoder (6,): force by
    the push of a blocked full position step (servo_kp · max_step), torque by that push at
    the peg's edge (· peg_size / 2). Shared by the distillation (``mjx_pih.pearl``)."""
    push = env.servo_kp * env.max_step_mm * MM
    edge = env.peg_size_mm * MM / 2
    return np.array([1 / push] * 3 + [1 / (push * edge)] * 3, np.float32)


def context_size(manifest: dict) -> int:
    """Inputs of the export's encoder: 2·obs + act + 1 (r or m), + 6 (f) for a force export."""
    signal = FT_SIZE if manifest["sensor"] == "force" else 1
    return 2 * int(manifest["obs_size"]) + int(manifest["action_size"]) + signal


def _check_force_scale(manifest: dict, env: EnvConfig) -> None:
    """A force export carries the f scale its encoder was distilled with; no other does."""
    if manifest["sensor"] != "force":
        if FORCE_SCALE_FIELD in manifest:
            raise ExportError(f"manifest field {FORCE_SCALE_FIELD} belongs to a force export, "
                              f"but sensor is {manifest['sensor']!r}")
        return
    if FORCE_SCALE_FIELD not in manifest:
        raise ExportError(f"manifest lacks the field {FORCE_SCALE_FIELD!r}, which an export "
                          "with sensor 'force' needs for its F/T encoder (a distilled encoder "
                          "on (o, a, o′, f))")
    scale = _vector(manifest[FORCE_SCALE_FIELD], FORCE_SCALE_FIELD, FT_SIZE)
    want = force_scale(env).astype(np.float64)
    for i in range(FT_SIZE):
        if not abs(scale[i] - want[i]) <= 1e-5 * want[i]:
            raise ExportError(f"manifest field {FORCE_SCALE_FIELD}[{i}] = {float(scale[i])!r}, "
                              f"but the F/T encoder was distilled with {float(want[i])!r} (the "
                              "env_config's servo push and peg size)")


def _check_scales(manifest: dict, env: EnvConfig, obs_scaling: str) -> None:
    """obs_scale (per dimension) and signal_scale: positive, finite, the trained ones."""
    scale = _vector(manifest["obs_scale"], "obs_scale", env.obs_size)
    signal = _number(manifest["signal_scale"], "signal_scale", 0, 1e9, low_open=True)
    want_obs, want_signal = input_scales(env, obs_scaling)
    for i in range(env.obs_size):
        if not scale[i] > 0:
            raise ExportError(f"manifest field obs_scale[{i}] must be > 0, got {float(scale[i])!r}")
        # The trainer's scales, up to float32 rounding: another scale feeds the networks
        # inputs they never saw.
        if not abs(scale[i] - want_obs[i]) <= 1e-5 * want_obs[i]:
            raise ExportError(f"manifest field obs_scale[{i}] = {float(scale[i])!r}, but the "
                              f"agent was trained with {float(want_obs[i])!r} ({obs_scaling} "
                              "scaling of the env_config's action steps)")
    if not abs(signal - want_signal) <= 1e-5 * want_signal:
        raise ExportError(f"manifest field signal_scale = {signal!r}, but the agent was "
                          f"trained with {want_signal!r} (1 / the position step)")


def validate(manifest) -> dict[str, tuple[int, ...]]:
    """Check every field the runner and the robot use; returns the declared array shapes.

    Schema (types, finiteness, ranges) and physics: the step bound within the trained action
    bound, the workspace inside the box the env_config allows (over the plate), sizes and
    variant consistent with the configs. Raises ExportError naming the field."""
    if not isinstance(manifest, dict):
        raise ExportError(f"manifest must be a JSON object, got {type(manifest).__name__}")
    for key in REQUIRED:
        if key not in manifest:
            raise ExportError(f"manifest lacks the field {key!r}")
    if type(manifest["format_version"]) is not int or \
            manifest["format_version"] != FORMAT_VERSION:
        raise ExportError(f"manifest field format_version is "
                          f"{_show(manifest['format_version'])}, not {FORMAT_VERSION}: read an "
                          "export with read_manifest, which upgrades older ones it may read")
    variant = _choice(manifest["variant"], "variant", VARIANTS)
    _choice(manifest["sensor"], "sensor", SENSORS)
    latent = _number(manifest["latent_size"], "latent_size", 1, MAX_LATENT, integer=True)
    env = env_config_from(manifest["env_config"])
    dims = env.action_size
    for key in ("obs_size", "action_size"):
        size = _number(manifest[key], key, 1, 4, integer=True)
        if size != dims:
            raise ExportError(f"manifest field {key} is {size}, but the env_config's "
                              f"{env.variant} variant has {dims}")
    length = _number(manifest["episode_length"], "episode_length", 1, MAX_EPISODE_LENGTH,
                     integer=True)
    if length != env.episode_length:
        raise ExportError(f"manifest field episode_length is {length}, the env_config says "
                          f"{env.episode_length}")

    step = _vector(manifest["step_bound"], "step_bound", dims)
    trained = trained_step_bound(env)
    for i in range(dims):
        # Relative slack for the float round trip only; not-inside form so NaN cannot pass.
        if not 0 < step[i] <= trained[i] * (1 + 1e-9):
            raise ExportError(f"manifest field step_bound[{i}] = {float(step[i])!r} must be in "
                              f"(0, {float(trained[i])!r}], the action bound the agent was "
                              "trained with")
    low = _vector(manifest["workspace_low"], "workspace_low", dims)
    high = _vector(manifest["workspace_high"], "workspace_high", dims)
    allowed_low, allowed_high = workspace(env)
    for i in range(dims):
        if not allowed_low[i] - 1e-9 <= low[i]:
            raise ExportError(f"manifest field workspace_low[{i}] = {float(low[i])!r} is outside "
                              f"the box over the plate (>= {float(allowed_low[i])!r})")
        if not high[i] <= allowed_high[i] + 1e-9:
            raise ExportError(f"manifest field workspace_high[{i}] = {float(high[i])!r} is "
                              f"outside the box over the plate (<= {float(allowed_high[i])!r})")
        # The safety layer aims 5 % of a step inside each face: the box must hold that.
        if not high[i] - low[i] > 0.1 * step[i]:
            raise ExportError(f"manifest fields workspace_low[{i}] = {float(low[i])!r} and "
                              f"workspace_high[{i}] = {float(high[i])!r} must have low < high")

    start = np.zeros(dims)
    start[2] = env.start_height_mm * MM
    if not np.all((low <= start) & (start <= high)):
        raise ExportError(f"manifest fields workspace_low {low.tolist()} and workspace_high "
                          f"{high.tolist()} must contain the start pose {start.tolist()}, or "
                          "the robot stops before its first move")

    pearl = manifest["pearl_config"]
    if not isinstance(pearl, dict):
        raise ExportError(f"manifest field pearl_config must be an object, got {_show(pearl)}")
    if pearl.get("variant") != variant:
        raise ExportError(f"manifest field pearl_config.variant is {pearl.get('variant')!r}, "
                          f"the manifest's variant {variant!r}")
    if pearl.get("latent_size") != latent:
        raise ExportError(f"manifest field pearl_config.latent_size is "
                          f"{pearl.get('latent_size')!r}, the manifest's latent_size {latent}")
    _choice(pearl.get("motion_source", "privileged"), "pearl_config.motion_source",
            MOTION_SOURCES)
    if pearl.get("use_context", True) is not True:  # its policy was trained at z = 0
        raise ExportError("manifest field pearl_config.use_context is "
                          f"{_show(pearl.get('use_context'))}: an agent trained without a "
                          "context (z = 0) has no encoder to deploy; the runner would infer z")
    # Configs saved before obs_scaling existed scaled every dimension by the position step.
    obs_scaling = _choice(pearl.get("obs_scaling", "uniform"), "pearl_config.obs_scaling",
                          OBS_SCALINGS)
    _check_scales(manifest, env, obs_scaling)
    _check_force_scale(manifest, env)

    if "train_tasks" in manifest:
        tasks = manifest["train_tasks"]
        if not isinstance(tasks, list) or not 1 <= len(tasks) <= MAX_TRAIN_TASKS:
            raise ExportError(f"manifest field train_tasks must be a list of 1 to "
                              f"{MAX_TRAIN_TASKS} tasks")
        reach = env.max_offset_mm * MM
        for i, task in enumerate(tasks):
            task = _vector(task, f"train_tasks[{i}]", 3)
            if not (np.all(np.abs(task[:2]) <= reach + 1e-9) and abs(task[2]) <= math.pi / 4):
                raise ExportError(f"manifest field train_tasks[{i}] = {task.tolist()} lies off "
                                  f"the plate (|x|, |y| <= {reach} m, |yaw| <= π/4)")
    return _check_layers(manifest["layers"])


# --- reading -----------------------------------------------------------------------------
def _plain_file(path: str, what: str, limit: int) -> None:
    if os.path.islink(path):
        raise ExportError(f"{path} is a symbolic link; an export's {what} must be a plain file "
                          "in its directory (refused)")
    if not os.path.exists(path):
        raise ExportError(f"export is missing {path}")
    if not os.path.isfile(path):
        raise ExportError(f"{path} is not a plain file")
    size = os.path.getsize(path)
    if size > limit:
        raise ExportError(f"{path} is {size} bytes, more than the {limit} an export's {what} "
                          "may have")


def read_manifest(directory: str, allow_unsigned: bool = False) -> dict:
    """The verified manifest of an export (checksum and every field), arrays not read."""
    if not os.path.isdir(directory):
        parent, base = os.path.split(os.path.abspath(directory))
        left = sorted(glob.glob(os.path.join(parent, f".{glob.escape(base)}.tmp-*.old")))
        hint = (f"; an interrupted write left the previous export at {left[-1]}" if left
                else "")
        raise ExportError(f"export directory {directory} does not exist or is not a "
                          f"directory{hint}")
    path = os.path.join(directory, MANIFEST_FILE)
    _plain_file(path, "manifest", MAX_MANIFEST_BYTES)
    try:
        with open(path, encoding="utf-8") as f:
            manifest = json.load(f)  # NaN / Infinity parse; validate names the field
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        raise ExportError(f"{path} is not valid JSON: {err}"[:500]) from None
    if not isinstance(manifest, dict):
        raise ExportError(f"manifest must be a JSON object, got {type(manifest).__name__}")
    version = manifest.get("format_version")
    if isinstance(version, bool) or version not in (FORMAT_VERSION, *UNSIGNED_VERSIONS):
        raise ExportError(f"manifest field format_version is {version!r}: an unknown export "
                          f"format version (this runner reads "
                          f"{', '.join(map(str, UNSIGNED_VERSIONS))} and {FORMAT_VERSION}); "
                          "re-export the run with mjx-pih-export")
    if version in UNSIGNED_VERSIONS:
        if not allow_unsigned:
            raise ExportError(f"{path} is format version {version}, written before manifests "
                              "were signed, so its limits are not covered by a checksum; "
                              "re-export it (mjx-pih-export) or allow unsigned exports "
                              "explicitly")
        manifest = upgrade(manifest)
    elif UPGRADED_FIELD in manifest:
        raise ExportError(f"manifest field {UPGRADED_FIELD} is set by the reader of unsigned "
                          "exports only; a signed manifest does not carry it")
    validate(manifest)  # first, so an edited field is named, not just the checksum
    if version == FORMAT_VERSION:
        digest = manifest.get(CHECKSUM_FIELD)
        if not isinstance(digest, str) or digest != manifest_digest(manifest):
            raise ExportError(f"{path} does not match its {CHECKSUM_FIELD} (a field was edited "
                              "or the file is corrupt)")
    return manifest


def upgrade(manifest: dict) -> dict:
    """An unsigned (format 1 or 2) manifest in the current layout, marked as upgraded.

    Format 1 had one ``obs_scale`` for every observation dimension: it is broadcast, exactly
    what its networks were trained with (yaw included, ×1/2 mm)."""
    version = manifest["format_version"]
    manifest = dict(manifest, format_version=FORMAT_VERSION, **{UPGRADED_FIELD: version})
    if version == 1:
        scale = manifest.get("obs_scale")
        if not isinstance(scale, (int, float)) or isinstance(scale, bool):
            raise ExportError(f"format-1 manifest: obs_scale must be a number, got {scale!r}")
        size = manifest.get("obs_size")
        if isinstance(size, bool) or not isinstance(size, int) or not 1 <= size <= 4:
            raise ExportError(f"manifest field obs_size must be an integer in [1, 4], got "
                              f"{size!r}")
        manifest["obs_scale"] = [scale] * size
    return manifest


def is_signed(manifest: dict) -> bool:
    """Whether a manifest returned by ``read`` was covered by its checksum on disk."""
    return UPGRADED_FIELD not in manifest


def _read_arrays(params_path: str, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """The float32 arrays of ``params.npz``, each zip entry's size checked before it is read."""
    need = {name: 4 * math.prod(shape) for name, shape in shapes.items()}
    _plain_file(params_path, "array file",
                sum(need.values()) + len(need) * (NPY_HEADER_BYTES + 512) + 2**16)
    arrays = {}
    try:
        with zipfile.ZipFile(params_path) as zf:
            infos = zf.infolist()
            entries = {}
            for info in infos:
                name = info.filename.removesuffix(".npy")
                if name not in shapes or not info.filename.endswith(".npy"):
                    raise ExportError(f"{params_path} holds {info.filename!r}, which the "
                                      "manifest does not list")
                if name in entries:
                    raise ExportError(f"{params_path} holds {info.filename!r} twice")
                if info.file_size > need[name] + NPY_HEADER_BYTES:
                    raise ExportError(f"{params_path}: {name} unpacks to {info.file_size} bytes, "
                                      f"more than its declared shape {list(shapes[name])} needs "
                                      "(refused before decompressing)")
                entries[name] = info
            missing = sorted(set(shapes) - set(entries))
            if missing:
                raise ExportError(f"arrays {missing} are listed in the manifest but missing "
                                  f"from {params_path}")
            for name, info in entries.items():
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        header = np.lib.format.read_array_header_1_0(f, NPY_HEADER_BYTES)
                    elif version == (2, 0):
                        header = np.lib.format.read_array_header_2_0(f, NPY_HEADER_BYTES)
                    else:
                        raise ExportError(f"{name}: unknown .npy version {version}")
                    shape, fortran, dtype = header
                    if dtype != np.dtype("<f4"):
                        raise ExportError(f"{name} holds {dtype} weights; an export holds "
                                          "float32 only")
                    if fortran or tuple(shape) != shapes[name]:
                        raise ExportError(f"{name} has shape {list(shape)}, the manifest says "
                                          f"{list(shapes[name])}")
                    data = f.read(need[name] + 1)  # bounded: one byte more tells of extra data
                if len(data) != need[name]:
                    raise ExportError(f"{name} holds {len(data)} bytes of data, its shape needs "
                                      f"{need[name]}")
                arrays[name] = np.frombuffer(data, "<f4").reshape(shape).copy()
    except ExportError:
        raise
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError,
            NotImplementedError) as err:
        raise ExportError(f"{params_path} is not a plain .npz array file: {err}"[:500]) from None
    return arrays


def read(directory: str, allow_unsigned: bool = False) -> tuple[dict[str, np.ndarray], dict]:
    """Load and verify an export; raises ExportError with the reason.

    Args:
      directory: the export directory.
      allow_unsigned: also read exports of a format without the manifest checksum (their
        fields are still validated); for simulation, never the robot's default.
    Returns:
      ({name: float32 array}, manifest)."""
    manifest = read_manifest(directory, allow_unsigned)
    shapes = _check_layers(manifest["layers"])
    arrays = _read_arrays(os.path.join(directory, PARAMS_FILE), shapes)
    for layer in manifest["layers"]:
        name = layer["name"]
        if sha256(arrays[name]) != layer["sha256"]:
            raise ExportError(f"{name} does not match its checksum (tampered or corrupt)")
        if not np.all(np.isfinite(arrays[name])):
            raise ExportError(f"{name} holds NaN or inf weights")
    return arrays, manifest


# --- writing -----------------------------------------------------------------------------
def check_destination(directory: str, overwrite: bool) -> None:
    """Refuse an export target that cannot or must not be written (before any work).

    An existing export is replaced only with ``overwrite``; a file, a symbolic link or a
    directory that is not an export never is."""
    directory = os.path.abspath(directory)
    if os.path.islink(directory):
        raise ExportError(f"{directory} is a symbolic link; write the export to a real path")
    if os.path.exists(directory):
        if not os.path.isdir(directory):
            raise ExportError(f"{directory} exists and is not a directory")
        contents = os.listdir(directory)
        if contents and MANIFEST_FILE not in contents:
            raise ExportError(f"{directory} exists and is not an export (no {MANIFEST_FILE}); "
                              "it is not replaced")
        if contents and not overwrite:
            raise ExportError(f"{directory} already holds an export; pass --force to replace it")
    parent = os.path.dirname(directory)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK | os.X_OK):
        raise ExportError(f"cannot write into {parent}")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _exchange(a: str, b: str) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _install(tmp: str, directory: str) -> None:
    """Put the finished export ``tmp`` at ``directory``; the old one (if any) goes last."""
    if not os.path.exists(directory) or not os.listdir(directory):
        if os.path.isdir(directory):
            os.rmdir(directory)
        os.rename(tmp, directory)
    elif _exchange(tmp, directory):
        shutil.rmtree(tmp)  # it now holds the old export
    else:  # no atomic swap here: keep the old one beside until the new one is in place
        old = tmp + ".old"
        os.rename(directory, old)
        os.rename(tmp, directory)
        shutil.rmtree(old)
    _fsync_dir(os.path.dirname(directory))


def _plain(value):
    """NumPy scalars and arrays as JSON numbers and lists."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def write(directory: str, arrays: dict[str, np.ndarray], manifest: dict,
          overwrite: bool = True) -> dict:
    """Write arrays and the signed manifest atomically; returns the manifest.

    Args:
      directory: the export directory (made; an existing export is replaced in one step
        when ``overwrite``, else refused).
      arrays: {name: floating array}, NaN and inf refused.
      manifest: the fields besides format_version, layers and the checksum (added here).
    Returns:
      The manifest as written. The manifest is validated as the reader would first, so no
      export is written that a runner would refuse."""
    converted = {}
    for name, value in arrays.items():
        value = np.asarray(value)
        if not np.issubdtype(value.dtype, np.floating):
            raise ExportError(f"{name} holds {value.dtype} values; an export holds float weights")
        if not np.all(np.isfinite(value)):
            raise ExportError(f"{name} holds NaN or inf weights; not exported")
        converted[name] = value.astype(np.float32)
    manifest = {k: v for k, v in manifest.items() if k not in (CHECKSUM_FIELD, UPGRADED_FIELD)}
    manifest.update(format_version=FORMAT_VERSION,
                    layers=[{"name": k, "shape": list(v.shape), "sha256": sha256(v)}
                            for k, v in sorted(converted.items())])
    try:  # exactly what a reader will parse
        manifest = json.loads(json.dumps(manifest, default=_plain))
    except (TypeError, ValueError) as err:
        raise ExportError(f"manifest is not plain JSON: {err}") from None
    validate(manifest)
    manifest[CHECKSUM_FIELD] = manifest_digest(manifest)
    directory = os.path.abspath(directory)
    check_destination(directory, overwrite)
    parent = os.path.dirname(directory)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(directory)}.tmp-", dir=parent)
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp's 0700 would hide the export from others
        with open(os.path.join(tmp, PARAMS_FILE), "wb") as f:
            np.savez(f, **converted)
            f.flush()
            os.fsync(f.fileno())
        with open(os.path.join(tmp, MANIFEST_FILE), "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        _install(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def sign_unsigned(directory: str) -> dict:
    """Rewrite an unsigned (format 1 or 2) export in the current, signed format, in place.

    Every field and array is checked first, as for deployment, and the weights are kept
    bit for bit; the manifest records the version it was signed from. Returns it."""
    arrays, manifest = read(directory, allow_unsigned=True)
    if is_signed(manifest):
        raise ExportError(f"{directory} is already a signed format-{FORMAT_VERSION} export")
    body = {k: v for k, v in manifest.items()
            if k not in ("format_version", "layers", CHECKSUM_FIELD, UPGRADED_FIELD)}
    body["signed_from_version"] = manifest[UPGRADED_FIELD]
    return write(directory, arrays, body, overwrite=True)
