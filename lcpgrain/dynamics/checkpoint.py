"""Checkpoints of a simulation: the full state in one HDF5 file, written atomically.

A checkpoint holds everything a :class:`~lcpgrain.dynamics.simulation.Simulation`
needs to go on exactly as if it had never stopped: the :class:`State` (positions,
rotations, velocities, wall points and velocities, bond status, the warm-start keys
and reactions, t, step), the energy ledger (cumulated terms and, when kept, the
per-step history), the counters (solver calls, steps not converged, largest
active set), the stage timings, optional user data, and a fingerprint of the
model. A run resumed from a checkpoint ends bit-identical to the uninterrupted run
(tests/test_faults.py).

Layout (``schema`` attribute of the root)::

    /                  attrs format = "lcpgrain checkpoint", version = 1, lcpgrain_version,
                             step, t, fingerprint (hex), content_hash (hex)
    /fingerprint       attrs field:<name> = sha256 of each Model field, value:<name> = the
                             value of each scalar field (for error messages)
    /state             the State dataclass: arrays as datasets, scalars as attrs,
                             attr __class__ = "module:qualname", attr __none__ = JSON list
                             of the fields that are None; /state/bond_state likewise
    /ledger            attrs keep_history, columns (JSON list); /ledger/total (StepEnergy);
                             /ledger/history/<column> one array per column (one row per step)
    /simulation        attrs solver_calls, steps_not_converged, max_active;
                             /simulation/times attrs (cumulated wall seconds per stage)
    /extra             optional user data (arrays as datasets, scalars as attrs, dicts as groups)

Fingerprint: SHA-256 over a canonical encoding of every field of the Model (the
shape table's arrays, masses, inertia, walls, gravity, dt, theta, friction, alert,
bond table, excluded pairs, solver, tol, max_iter, gyroscopic): floats by their
exact bits, arrays by dtype, shape and bytes. A checkpoint is restored only into a
model with the same fingerprint; otherwise :class:`CheckpointMismatch` names the
fields that differ.

Integrity: ``content_hash`` is a SHA-256 over every dataset and attribute of the
file (except itself), checked on reading, so that a truncated, partly written or
modified file is refused (:class:`CheckpointError`) rather than resumed.

Atomicity (:func:`lcpgrain.io.atomic.atomic_hdf5`): the file is built in memory, written
to a temporary file in the destination folder, fsync'ed, then renamed over the target
(``os.replace``) and the folder fsync'ed; on any error (a full disk, an interruption) the
temporary file is removed and the previous checkpoint, if any, is left as it was. A
process killed with SIGKILL while writing leaves at most a stale
``.<name>.<pid>-<id>.tmp`` beside an intact target.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from lcpgrain.io.atomic import atomic_hdf5

__all__ = ["CheckpointError", "CheckpointMismatch", "CheckpointWriteError", "Checkpoint", "model_fingerprint",
           "write_checkpoint", "read_checkpoint", "FORMAT", "VERSION"]

FORMAT = "lcpgrain checkpoint"
VERSION = 1
_SCHEMA = ("lcpgrain checkpoint 1: /state (State), /ledger (total, history), /simulation (counters, times), "
           "/fingerprint (model), /extra (user data); see lcpgrain.dynamics.checkpoint")
_REQUIRED = ("/state", "/ledger", "/ledger/total", "/simulation", "/simulation/times", "/fingerprint")


class CheckpointError(ValueError):
    """A checkpoint cannot be read, does not belong to the model, or cannot be written.

    The message reads ``"<file>: field <path>: <what is wrong>"`` or ``"<file>: <what>"``.

    Attributes
    ----------
    path : str
        The checkpoint file.
    field : str or None
        The HDF5 path (or Model field) at fault, if one is.
    """

    def __init__(self, message: str, path: str = "", field: str | None = None):
        super().__init__(message)
        self.path = path
        self.field = field

    def __reduce__(self):
        return (type(self), (str(self), self.path, self.field))


class CheckpointMismatch(CheckpointError):
    """The checkpoint was written for another scene (another model fingerprint).

    Attributes
    ----------
    fields : list of str
        The Model fields whose fingerprints differ.
    """

    def __init__(self, message: str, path: str = "", fields=()):
        super().__init__(message, path, ", ".join(fields) or None)
        self.fields = list(fields)

    def __reduce__(self):
        return (type(self), (str(self), self.path, self.fields))


class CheckpointWriteError(CheckpointError):
    """Writing a checkpoint failed (full disk, permissions, ...); the target is left unchanged.

    Attributes
    ----------
    errno : int or None
        The operating system's error number, when the cause was an OSError.
    """

    def __init__(self, message: str, path: str = "", errno: int | None = None):
        super().__init__(message, path, None)
        self.errno = errno

    def __reduce__(self):
        return (type(self), (str(self), self.path, self.errno))


def _err(path, field, what) -> CheckpointError:
    src = os.fspath(path)
    return CheckpointError(f"{src}: field {field}: {what}" if field else f"{src}: {what}", src, field)


# ----------------------------------------------------------------------------- canonical encoding

def _feed(h, obj, where: str) -> None:
    """Feed a canonical, type-tagged encoding of ``obj`` to the hash ``h``."""
    if obj is None:
        h.update(b"N;")
    elif isinstance(obj, (bool, np.bool_)):
        h.update(b"B1;" if obj else b"B0;")
    elif isinstance(obj, (int, np.integer)):
        h.update(b"I%d;" % int(obj))
    elif isinstance(obj, (float, np.floating)):
        h.update(b"F" + float(obj).hex().encode() + b";")
    elif isinstance(obj, str):
        b = obj.encode("utf-8")
        h.update(b"S%d:" % len(b) + b)
    elif isinstance(obj, bytes):
        h.update(b"Y%d:" % len(obj) + obj)
    elif isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError(f"{where}: object arrays cannot be fingerprinted")
        a = np.ascontiguousarray(obj)
        h.update(b"A" + a.dtype.str.encode() + repr(a.shape).encode() + b":")
        h.update(a.tobytes())
    elif isinstance(obj, (tuple, list)):
        h.update(b"T%d:" % len(obj))
        for k, v in enumerate(obj):
            _feed(h, v, f"{where}[{k}]")
    elif isinstance(obj, dict):
        h.update(b"M%d:" % len(obj))
        for k in sorted(obj, key=str):
            _feed(h, str(k), where)
            _feed(h, obj[k], f"{where}[{k!r}]")
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(b"D" + type(obj).__qualname__.encode() + b":")
        for f in dataclasses.fields(obj):
            if not f.compare:  # caches (e.g. BondTable._cache, the detection plan) follow from the fields
                continue
            if f.metadata.get("fingerprint") == "unless-default" and getattr(obj, f.name) == f.default:
                continue   # a field added later, at its default: the fingerprints of earlier checkpoints hold
            _feed(h, f.name, where)
            _feed(h, getattr(obj, f.name), f"{where}.{f.name}")
    else:
        raise TypeError(f"{where}: cannot fingerprint a value of type {type(obj).__name__}")


def _digest(obj, where: str) -> str:
    h = hashlib.sha256()
    _feed(h, obj, where)
    return h.hexdigest()


def _is_scalar(v) -> bool:
    return v is None or isinstance(v, (bool, int, float, str, np.bool_, np.integer, np.floating))


def model_fingerprint(model) -> tuple[str, dict[str, str], dict[str, object]]:
    """Fingerprint of a Model: (combined hex digest, digest per field, value of each scalar field).

    Every dataclass field of the model enters (shapes, mass, inertia, inv_inertia,
    walls, gravity, dt, theta, mu, mu_wall, alert, bonds, exclude_pairs, solver, tol,
    max_iter, gyroscopic, and any field added later), encoded exactly (float bits,
    array dtype, shape and bytes). Cached values (``Minv``) are left out: they follow
    from the fields.

    Raises
    ------
    CheckpointError
        A field holds a value that has no canonical encoding.
    """
    per, values = {}, {}
    for f in dataclasses.fields(model):
        v = getattr(model, f.name)
        if f.metadata.get("fingerprint") == "unless-default" and v == f.default:
            continue   # a field added later, at its default: the fingerprints of earlier checkpoints hold
        try:
            per[f.name] = _digest(v, f"model.{f.name}")
        except TypeError as exc:
            raise CheckpointError(f"model field '{f.name}' cannot be fingerprinted: {exc}", "", f.name) from None
        if _is_scalar(v):
            values[f.name] = v
    h = hashlib.sha256()
    for name in sorted(per):
        h.update(f"{name}={per[name]};".encode())
    return h.hexdigest(), per, values


# ----------------------------------------------------------------------------- plan: path -> attrs dict | array

def _attr_value(v, where: str):
    if isinstance(v, (bool, np.bool_)):
        return np.bool_(v)
    if isinstance(v, (int, np.integer)):
        return np.int64(v)
    if isinstance(v, (float, np.floating)):
        return np.float64(v)
    if isinstance(v, str):
        return v
    raise TypeError(f"{where}: a scalar must be bool, int, float or str, got {type(v).__name__}")


def _encode_dataclass(plan: dict, path: str, obj) -> None:
    cls = type(obj)
    attrs = {"__class__": f"{cls.__module__}:{cls.__qualname__}"}
    nones = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        where = f"{path}/{f.name}"
        if v is None and f.metadata.get("checkpoint") == "optional":
            continue   # a field added later, at None: read back as its default
        if v is None:
            nones.append(f.name)
        elif isinstance(v, np.ndarray):
            if v.dtype.hasobject:
                raise TypeError(f"{where}: object arrays cannot be stored")
            plan[where] = np.ascontiguousarray(v)
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            _encode_dataclass(plan, where, v)
        else:
            attrs[f.name] = _attr_value(v, where)
    attrs["__none__"] = json.dumps(nones)
    plan[path] = attrs


def _encode_extra(plan: dict, path: str, d: dict) -> None:
    attrs = {}
    for k, v in d.items():
        if not isinstance(k, str) or not k or "/" in k or k.startswith("__"):
            raise TypeError(f"{path}: key {k!r} must be a non-empty string without '/' nor a leading '__'")
        where = f"{path}/{k}"
        if isinstance(v, dict):
            _encode_extra(plan, where, v)
        elif _is_scalar(v) and v is not None:
            attrs[k] = _attr_value(v, where)
        else:
            a = np.asarray(v)
            if a.dtype.hasobject or a.dtype.kind in "USV":
                raise TypeError(f"{where}: arrays must be numeric or bool, got dtype {a.dtype}")
            plan[where] = np.ascontiguousarray(a)
    plan[path] = attrs


def _content_hash(plan: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(plan):
        val = plan[key]
        _feed(h, key, key)
        if isinstance(val, dict):
            _feed(h, {k: v for k, v in val.items() if not (key == "/" and k == "content_hash")}, key)
        else:
            _feed(h, val, key)
    return h.hexdigest()


def _emit(f: h5py.File, plan: dict) -> None:
    """Write the plan into an open file (groups first, in sorted order)."""
    for key in sorted(plan):
        val = plan[key]
        if isinstance(val, dict):
            g = f if key == "/" else f.require_group(key)
            for k, v in val.items():
                g.attrs[k] = v
        else:
            f.create_dataset(key, data=val)


# ----------------------------------------------------------------------------- the checkpoint object

@dataclass
class Checkpoint:
    """What a checkpoint file holds, decoded (see the module docstring).

    Attributes
    ----------
    path : str
    step : int
    t : float, s
    state : State
    ledger_total : StepEnergy
    keep_history : bool
    history : list of dict
        One dict per step (t, step, energy terms), empty when not kept.
    counters : dict
        solver_calls, steps_not_converged, max_active.
    times : dict
        Cumulated wall seconds per stage.
    extra : dict
        The user data stored with the checkpoint (arrays and scalars).
    fingerprint : str
    lcpgrain_version : str
    """

    path: str
    step: int
    t: float
    state: object
    ledger_total: object
    keep_history: bool
    history: list
    counters: dict
    times: dict
    extra: dict = field(default_factory=dict)
    fingerprint: str = ""
    lcpgrain_version: str = ""


def _plan(*, state, ledger, counters: dict, times: dict, extra: dict | None, fingerprint) -> dict:
    import lcpgrain

    fp, per, values = fingerprint
    plan: dict = {}
    fpa = {f"field:{k}": v for k, v in per.items()}
    for k, v in values.items():
        fpa[f"value:{k}"] = "None" if v is None else _attr_value(v, f"/fingerprint/value:{k}")
    plan["/fingerprint"] = fpa
    _encode_dataclass(plan, "/state", state)
    _encode_dataclass(plan, "/ledger/total", ledger.total)
    cols = list(ledger.history[0].keys()) if ledger.history else []
    plan["/ledger"] = {"keep_history": np.bool_(ledger.keep_history), "columns": json.dumps(cols),
                       "rows": np.int64(len(ledger.history))}
    if cols:
        plan["/ledger/history"] = {}
        for c in cols:
            dtype = np.int64 if c == "step" else np.float64
            plan[f"/ledger/history/{c}"] = np.array([row[c] for row in ledger.history], dtype=dtype)
    plan["/simulation"] = {k: np.int64(v) for k, v in counters.items()}
    plan["/simulation/times"] = {k: np.float64(v) for k, v in times.items()}
    if extra:
        _encode_extra(plan, "/extra", extra)
    plan["/"] = {"format": FORMAT, "version": np.int64(VERSION), "schema": _SCHEMA,
                 "lcpgrain_version": str(getattr(lcpgrain, "__version__", "")), "step": np.int64(state.step),
                 "t": np.float64(state.t), "fingerprint": fp}
    plan["/"]["content_hash"] = _content_hash(plan)
    return plan


def check_destination(path) -> Path:
    """The checkpoint's target as a Path; raises CheckpointError if it cannot be written there."""
    src = os.fspath(path)
    target = Path(src)
    if not target.parent.is_dir():
        raise _err(src, None, f"folder {str(target.parent)!r} does not exist")
    if target.is_dir():
        raise _err(src, None, "is a directory")
    return target


def write_checkpoint(path, *, state, ledger, counters: dict, times: dict, fingerprint, extra: dict | None = None
                     ) -> Path:
    """Write a checkpoint atomically (temporary file in the same folder, fsync, rename).

    Parameters
    ----------
    path : str or os.PathLike
        The checkpoint file (replaced when complete).
    state : State
    ledger : Ledger
    counters : dict of int
    times : dict of float
    fingerprint : tuple
        :func:`model_fingerprint` of the model.
    extra : dict, optional
        User data: arrays, scalars (bool, int, float, str) and nested dicts.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    CheckpointError
        The folder does not exist, the target is a directory, or ``extra`` holds a
        value that cannot be stored.
    CheckpointWriteError
        The write failed (e.g. no space left on the device); the target is unchanged.
    """
    src = os.fspath(path)
    target = check_destination(path)
    try:
        plan = _plan(state=state, ledger=ledger, counters=counters, times=times, extra=extra,
                     fingerprint=fingerprint)
    except TypeError as exc:
        raise _err(src, None, f"cannot be stored: {exc}") from None
    try:
        with atomic_hdf5(target, environment=False, mkdir=False, sync_folder=True) as f:
            _emit(f, plan)
    except (OSError, RuntimeError) as exc:
        no = exc.errno if isinstance(exc, OSError) else None
        raise CheckpointWriteError(f"{src}: checkpoint write failed, previous file left unchanged: {exc}",
                                   src, no) from exc
    return target


# ----------------------------------------------------------------------------- reading

def _read_plan(f: h5py.File, src: str) -> dict:
    plan = {"/": dict(f.attrs)}

    def visit(name, obj):
        key = "/" + name
        if isinstance(obj, h5py.Group):
            plan[key] = dict(obj.attrs)
        else:
            plan[key] = obj[()]

    f.visititems(visit)
    return plan


def _scalar(v):
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return v


def _decode_dataclass(plan: dict, path: str, src: str):
    attrs = plan.get(path)
    if not isinstance(attrs, dict):
        raise _err(src, path, "is missing")
    cpath = attrs.get("__class__")
    if not isinstance(cpath, str) or ":" not in cpath or not cpath.startswith("lcpgrain."):
        raise _err(src, path, f"has no lcpgrain class (attribute __class__ = {cpath!r})")
    mod, qual = cpath.split(":", 1)
    try:
        cls = importlib.import_module(mod)
        for part in qual.split("."):
            cls = getattr(cls, part)
    except (ImportError, AttributeError):
        raise _err(src, path, f"class {cpath} does not exist in this lcpgrain") from None
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise _err(src, path, f"{cpath} is not a dataclass")
    try:
        nones = set(json.loads(attrs.get("__none__", "[]")))
    except (TypeError, ValueError):
        raise _err(src, path, "attribute __none__ is not a JSON list") from None
    kw = {}
    for f in dataclasses.fields(cls):
        where = f"{path}/{f.name}"
        if f.name in nones:
            kw[f.name] = None
        elif f.name in attrs:
            kw[f.name] = _scalar(attrs[f.name])
        elif where in plan:
            v = plan[where]
            if isinstance(v, dict):
                kw[f.name] = _decode_dataclass(plan, where, src)
            else:
                if not isinstance(v, np.ndarray):
                    raise _err(src, where, "is a scalar dataset, expected an array")
                kw[f.name] = np.array(v)  # writable copy
        elif f.metadata.get("checkpoint") == "optional":
            kw[f.name] = f.default
        else:
            raise _err(src, where, f"is missing ({cls.__name__} field '{f.name}')")
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise _err(src, path, f"cannot rebuild {cls.__name__}: {exc}") from None


def _decode_extra(plan: dict, path: str) -> dict:
    out = {k: _scalar(v) for k, v in plan.get(path, {}).items()}
    pre = path + "/"
    for key, val in plan.items():
        if key.startswith(pre) and "/" not in key[len(pre):]:
            name = key[len(pre):]
            out[name] = _decode_extra(plan, key) if isinstance(val, dict) else np.array(val)
    return out


def _compare_fingerprint(plan: dict, model, src: str) -> str:
    fp, per, values = model_fingerprint(model)
    stored = plan.get("/fingerprint", {})
    if plan["/"].get("fingerprint") == fp:
        return fp
    diff, parts = [], []
    names = sorted(set(per) | {k[6:] for k in stored if k.startswith("field:")})
    for name in names:
        if stored.get(f"field:{name}") != per.get(name):
            diff.append(name)
            if f"field:{name}" not in stored:
                parts.append(f"{name} (not in the checkpoint)")
            elif name not in per:
                parts.append(f"{name} (not in this model)")
            elif name in values and f"value:{name}" in stored:
                parts.append(f"{name}: checkpoint {_scalar(stored[f'value:{name}'])!r}, model {values[name]!r}")
            else:
                parts.append(name)
    what = "; ".join(parts) if parts else "the combined fingerprint"
    raise CheckpointMismatch(f"{src}: checkpoint written for another scene: the model differs in {what}", src,
                             diff or ["fingerprint"])


def read_checkpoint(path, model) -> Checkpoint:
    """Read and check a checkpoint for ``model``.

    Parameters
    ----------
    path : str or os.PathLike
    model : Model
        The model to resume; its fingerprint must be the checkpoint's.

    Returns
    -------
    Checkpoint

    Raises
    ------
    CheckpointError
        Missing file, a directory, not HDF5, truncated or corrupt (content hash), not
        an lcpgrain checkpoint, an unsupported version, missing groups or fields, or
        a state that does not fit the model (shapes, dtypes, non-finite values).
    CheckpointMismatch
        The checkpoint belongs to another scene (model fingerprint differs).
    """
    from lcpgrain.dynamics.energy import StepEnergy
    from lcpgrain.dynamics.model import State

    src = os.fspath(path)
    p = Path(src)
    if not p.exists():
        raise _err(src, None, "checkpoint file not found")
    if p.is_dir():
        raise _err(src, None, "is a directory, not a checkpoint file")
    try:
        is_h5 = h5py.is_hdf5(p)
    except OSError as exc:
        raise _err(src, None, f"cannot be read: {exc}") from None
    if not is_h5:
        raise _err(src, None, "not an HDF5 file (no HDF5 signature): not a checkpoint")
    try:
        with h5py.File(p, "r") as f:
            fmt = f.attrs.get("format")
            if fmt != FORMAT:
                raise _err(src, None, f"not an lcpgrain checkpoint (root attribute format = {_scalar(fmt)!r}, "
                                      f"expected {FORMAT!r})")
            ver = f.attrs.get("version")
            if not isinstance(ver, (int, np.integer)) or int(ver) != VERSION:
                raise _err(src, None, f"checkpoint version {_scalar(ver)!r} is not supported (this lcpgrain reads "
                                      f"version {VERSION})")
            plan = _read_plan(f, src)
    except CheckpointError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError) as exc:
        raise _err(src, None, f"cannot be read (truncated or corrupt file?): {exc}") from None
    for g in _REQUIRED:
        if not isinstance(plan.get(g), dict):
            raise _err(src, g, "is missing" if g not in plan else "is a dataset, expected a group")
    stored_hash = plan["/"].get("content_hash")
    if not isinstance(stored_hash, str):
        raise _err(src, None, "has no content_hash attribute (partly written?)")
    try:
        actual = _content_hash(plan)
    except TypeError as exc:
        raise _err(src, None, f"holds a value lcpgrain never writes (corrupt or foreign file): {exc}") from None
    if actual != stored_hash:
        raise _err(src, None, "content hash mismatch: the file is corrupt (modified, truncated or partly "
                              "written)")
    fp = _compare_fingerprint(plan, model, src)
    state = _decode_dataclass(plan, "/state", src)
    if not isinstance(state, State):
        raise _err(src, "/state", f"holds a {type(state).__name__}, expected a State")
    total = _decode_dataclass(plan, "/ledger/total", src)
    if not isinstance(total, StepEnergy):
        raise _err(src, "/ledger/total", f"holds a {type(total).__name__}, expected a StepEnergy")
    lg = plan["/ledger"]
    try:
        cols = json.loads(lg.get("columns", "[]"))
        rows = int(lg.get("rows", 0))
    except (TypeError, ValueError):
        raise _err(src, "/ledger", "attributes columns/rows are malformed") from None
    history = []
    if cols:
        arrays = {}
        for c in cols:
            a = plan.get(f"/ledger/history/{c}")
            if not isinstance(a, np.ndarray) or a.shape != (rows,):
                raise _err(src, f"/ledger/history/{c}", f"is missing or has not {rows} rows")
            arrays[c] = a.tolist()
        history = [{c: arrays[c][k] for c in cols} for k in range(rows)]
    counters = {k: _scalar(v) for k, v in plan["/simulation"].items()}
    times = {k: _scalar(v) for k, v in plan["/simulation/times"].items()}
    from lcpgrain.dynamics.model import ModelError, validate_state

    try:
        validate_state(model, state)
    except ModelError as exc:
        fld = getattr(exc, "field", None)
        raise _err(src, f"/state/{fld}" if fld else "/state", str(exc)) from None
    return Checkpoint(path=src, step=int(state.step), t=float(state.t), state=state, ledger_total=total,
                      keep_history=bool(lg.get("keep_history", True)), history=history, counters=counters,
                      times=times, extra=_decode_extra(plan, "/extra") if "/extra" in plan else {},
                      fingerprint=fp, lcpgrain_version=str(plan["/"].get("lcpgrain_version", "")))
