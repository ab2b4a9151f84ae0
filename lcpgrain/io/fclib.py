"""FCLIB HDF5 files: read and write frictional-contact problems (local and global).

FCLIB (Acary, Brémond, Huber 2014; https://frictionalcontactlibrary.github.io) stores
one frictional-contact problem per HDF5 file. This module reads every layout found in
the wild (checked on the Siconos/LMGC90 files of ``shared/data/fclib``) and writes files
that fclib's own C reader (``fclib_read_local`` / ``fclib_read_global``) accepts.

API: :func:`read_problem`, :func:`write_problem`, :func:`read_solution`,
:func:`read_guesses`, :func:`describe_file` (the stored layout, for diagnostics) and
:class:`FclibError`.

Layout
------
Local problem, u = W r + q (:class:`~lcpgrain.problem.ContactProblem`)::

    /fclib_local/spacedim              int32 (1,)  = 3
    /fclib_local/W/{nzmax,m,n,nz}      int32 (1,)  each
    /fclib_local/W/{p,i}               int32 arrays (see "Matrix storage")
    /fclib_local/W/x                   float64 array
    /fclib_local/vectors/q             float64 (3m,)
    /fclib_local/vectors/mu            float64 (m,)
    /fclib_local/info/{title,description,math_info}   strings (optional)

Global problem, M v = f + H r, u = H^T v + w
(:class:`~lcpgrain.problem.GlobalContactProblem`); H is stored n x 3m (dofs x contact
rows), exactly as lcpgrain holds it::

    /fclib_global/spacedim             int32 (1,)  = 3
    /fclib_global/M/...                (n x n)   same fields as W
    /fclib_global/H/...                (n x 3m)
    /fclib_global/vectors/f            float64 (n,)
    /fclib_global/vectors/w            float64 (3m,)
    /fclib_global/vectors/mu           float64 (m,)
    /fclib_global/info/...             strings (optional)

Solutions and initial guesses (both forms)::

    /solution/{r,u}      float64 (3m,),   /solution/v  float64 (n,)  (global only)
    /solution            HDF5 attributes: scalar metadata (method, error, error_q,
                         iterations, wall_s, ...): an lcpgrain addition, ignored by fclib
    /guesses/number_of_guesses          int32 (1,)
    /guesses/1/{r,u,v}, /guesses/2/..., ...

lcpgrain extensions (not part of FCLIB; other readers ignore them, since fclib reads
its datasets by name)::

    /fclib_local/vectors/cohesion      float64 (m,)  cohesion impulses c_a >= 0 (N s)
    /fclib_global/vectors/cohesion     float64 (m,)
    /fclib_local/vectors/ids           int64 (m,)    persistent contact identities
    /fclib_global/vectors/ids          int64 (m,)
    .../info  attributes               non-string info values (int, float, bool)

The cohesion vector is written only when some c_a > 0 (a problem without bonds is a
plain FCLIB problem). Info strings are read from the datasets of the info group (bytes
or str, undecodable bytes replaced by U+FFFD) and merged with the scalar attributes of
that group (the Siconos files keep e.g. ``numberOfDegreeOfFreedom`` there).

Matrix storage
--------------
Selected by ``nz`` (CSparse conventions, which the files and Siconos follow; the
comment in ``fclib.h`` that swaps ``i`` and ``p`` for triplets is wrong):

``nz >= 0`` -- triplets
    ``nz`` entries; ``i[k]`` is the ROW and ``p[k]`` the COLUMN of ``x[k]``;
    duplicates are summed.
``nz == -1`` -- compressed columns (CSC)
    ``p`` has n+1 entries, the row indices of column j are ``i[p[j]:p[j+1]]``.
``nz == -2`` -- compressed rows (CSR)
    ``p`` has m+1 entries, the column indices of row k are ``i[p[k]:p[k+1]]``.

``nzmax`` (the allocated size) may exceed the entries used: only the first ``nz``
(triplets) or ``p[-1]`` (compressed) entries of ``i`` and ``x`` are read.
Integer fields are int32 arrays of length 1; scalars are accepted too. An ``M`` stored
as its upper triangle only (LMGC90's files: every entry has row <= column) is detected
and symmetrised, M = U + U^T - diag(U), with a warning
(:meth:`GlobalContactProblem.symmetrise_upper`).

What this module writes: ``W`` as CSR (``nz = -2``) by default, ``M`` and ``H`` as
triplets (``nz = nnz``, the layout of the Siconos global files) by default; any of the
three with ``storage="csr" | "csc" | "triplet"``. Always ``nzmax`` = the number of
stored entries (so ``i``, ``p``, ``x`` have exactly the lengths fclib's C reader
allocates), int32 length-1 integers, strings as fixed-length NUL-terminated scalars
(as ``H5LTmake_dataset_string`` makes them), ``spacedim`` = 3, no chunking or
compression. The matrix written is the problem's canonical CSR (sorted, duplicates
summed, explicit zeros kept), so reading a file this module wrote gives back
bit-identical ``indptr``, ``indices`` and ``data`` for every storage.

Errors
------
Every failure is a :class:`FclibError` (a :class:`~lcpgrain.problem.ProblemError`, hence a
``ValueError``) whose message starts with the file and, when there is one, the HDF5
field, e.g. ``"Box.hdf5: field /fclib_global/M/i: row index 450 out of range [0, 450)"``.
A write goes to a temporary file in the destination folder, renamed into place only
when complete: on any error the temporary file is removed and the target untouched.
"""
from __future__ import annotations

import os
import re
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import scipy.sparse as sp

from lcpgrain.io._atomic import write_bytes_durably
from lcpgrain.provenance import environment_json
from lcpgrain.problem import ContactProblem, GlobalContactProblem, ProblemError

__all__ = ["FclibError", "read_problem", "write_problem", "read_solution", "read_guesses",
           "describe_file", "STORAGES"]

#: Storage names accepted by :func:`write_problem` and their FCLIB ``nz`` code
#: (triplets use nz = number of entries, >= 0).
STORAGES = {"csr": -2, "csc": -1, "triplet": 0}

_LOCAL = "/fclib_local"
_GLOBAL = "/fclib_global"
_INT32_MAX = np.iinfo(np.int32).max
_SOLUTION_ARRAYS = ("r", "u", "v")


class FclibError(ProblemError):
    """An FCLIB file cannot be read or written.

    The message reads ``"<file>: field <hdf5 path>: <what is wrong>"`` (or
    ``"<file>: <what is wrong>"`` when no single field is at fault).

    Attributes
    ----------
    source : str
        The file concerned.
    field : str or None
        The HDF5 path of the field at fault, if any.
    """

    def __init__(self, message: str, source: str = "", field: str | None = None):
        super().__init__(message)
        self.source = source
        self.field = field

    def __reduce__(self):
        return (type(self), (str(self), self.source, self.field))


def _error(source: str, field: str | None, what: str) -> FclibError:
    where = f"{source}: field {field}: " if field else f"{source}: "
    return FclibError(where + what, source, field)


# --------------------------------------------------------------------------- reading


class _Reader:
    """Typed access to the datasets of one open file; every error names the field."""

    def __init__(self, f: h5py.File, source: str):
        self.f = f
        self.src = source

    def err(self, field: str | None, what: str) -> FclibError:
        return _error(self.src, field, what)

    # -- generic access
    def node(self, name: str, required: bool = True):
        try:
            obj = self.f.get(name)
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise self.err(name, f"cannot be read (truncated or corrupt file?): {exc}") from None
        if obj is None:
            if required:
                raise self.err(name, "is missing")
            return None
        return obj

    def dataset(self, name: str, required: bool = True) -> h5py.Dataset | None:
        obj = self.node(name, required)
        if obj is None:
            return None
        if not isinstance(obj, h5py.Dataset):
            raise self.err(name, "is a group, expected a dataset")
        return obj

    def group(self, name: str, required: bool = True) -> h5py.Group | None:
        obj = self.node(name, required)
        if obj is None:
            return None
        if not isinstance(obj, h5py.Group):
            raise self.err(name, "is a dataset, expected a group")
        return obj

    def _numeric(self, name: str, ds: h5py.Dataset, what: str) -> np.ndarray:
        kind = ds.dtype.kind
        if kind not in "iuf":
            shown = "strings" if kind in "SUO" else f"dtype {ds.dtype}"
            raise self.err(name, f"holds {shown}, expected {what}")
        try:
            a = ds[()]
        except (OSError, ValueError, TypeError, RuntimeError) as exc:
            raise self.err(name, f"cannot be read (truncated or corrupt file?): {exc}") from None
        a = np.asarray(a)
        if a.ndim > 1:
            if sum(d != 1 for d in a.shape) > 1:
                raise self.err(name, f"must be a vector, got shape {a.shape}")
        return a.reshape(-1)

    def ints(self, name: str, required: bool = True) -> np.ndarray | None:
        """An integer array (int64); integral floats are accepted, as H5LTread_dataset_int does."""
        ds = self.dataset(name, required)
        if ds is None:
            return None
        a = self._numeric(name, ds, "integers")
        if a.dtype.kind == "f":
            bad = ~np.isfinite(a) | (a != np.round(a))
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise self.err(name, f"holds the non-integer value {a[k]} at index {k}, expected integers")
        if a.size and (a.max() > np.iinfo(np.int64).max or a.min() < np.iinfo(np.int64).min):
            raise self.err(name, "holds integers beyond the int64 range")
        return a.astype(np.int64)

    def int_scalar(self, name: str, required: bool = True) -> int | None:
        """One integer: an array of length 1 (FCLIB) or a scalar dataset."""
        a = self.ints(name, required)
        if a is None:
            return None
        if a.size != 1:
            raise self.err(name, f"must hold one integer, got {a.size} values")
        return int(a[0])

    def floats(self, name: str, size: int | None = None, *, required: bool = True,
               finite: bool = True, against: str = "") -> np.ndarray | None:
        """A float64 vector, optionally of a given length, finite unless told."""
        ds = self.dataset(name, required)
        if ds is None:
            return None
        a = self._numeric(name, ds, "numbers").astype(np.float64)
        if size is not None and a.size != size:
            raise self.err(name, f"has {a.size} entries, expected {size}{' (' + against + ')' if against else ''}")
        if finite:
            self.check_finite(name, a)
        return a

    def check_finite(self, name: str, a: np.ndarray) -> None:
        bad = ~np.isfinite(a)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise self.err(name, f"has a non-finite value {a[k]} at index {k}")

    def nonnegative(self, name: str, a: np.ndarray, what: str) -> None:
        if (a < 0).any():
            k = int(np.flatnonzero(a < 0)[0])
            raise self.err(name, f"{what} is negative ({a[k]}) at contact {k}")

    # -- FCLIB pieces
    def form(self, form: str | None) -> str:
        has_l = _LOCAL in self.f
        has_g = _GLOBAL in self.f
        if form is not None:
            if form not in ("local", "global"):
                raise ValueError(f"form must be 'local', 'global' or None, got {form!r}")
            base = _LOCAL if form == "local" else _GLOBAL
            if base not in self.f:
                raise self.err(base, f"is missing (asked for the {form} form)")
            return form
        if has_l and has_g:
            raise self.err(None, "holds both /fclib_local and /fclib_global: pass form='local' or 'global'")
        if has_g:
            return "global"
        if has_l:
            return "local"
        top = sorted(self.f.keys())
        raise self.err("/fclib_local or /fclib_global",
                       f"is missing: not an FCLIB file (top-level entries: {top})")

    def spacedim(self, base: str) -> None:
        d = self.int_scalar(base + "/spacedim")
        if d != 3:
            raise self.err(base + "/spacedim", f"is {d}; lcpgrain reads 3-D problems only (spacedim 3)")

    def shape(self, g: str) -> tuple[int, int]:
        m = self.int_scalar(g + "/m")
        n = self.int_scalar(g + "/n")
        for k, v in (("m", m), ("n", n)):
            if v < 0:
                raise self.err(f"{g}/{k}", f"is negative ({v})")
        return m, n

    def matrix(self, g: str) -> tuple[sp.csr_matrix, dict]:
        """Read one FCLIB matrix group; return it as CSR and a description of its layout."""
        self.group(g)
        m, n = self.shape(g)
        nz = self.int_scalar(g + "/nz")
        nzmax = self.int_scalar(g + "/nzmax", required=False)
        i = self.ints(g + "/i")
        p = self.ints(g + "/p")
        x = self.floats(g + "/x", finite=False)
        if nz >= 0:
            storage, used = "triplet", nz
            for name, a in (("i", i), ("p", p), ("x", x)):
                if a.size < nz:
                    raise self.err(f"{g}/{name}", f"has {a.size} entries, fewer than nz = {nz} (triplets)")
            i, p, x = i[:nz], p[:nz], x[:nz]
            self._in_range(g + "/i", i, m, "row")
            self._in_range(g + "/p", p, n, "column")
        elif nz in (-1, -2):
            storage = "csc" if nz == -1 else "csr"
            outer, inner = (n, m) if nz == -1 else (m, n)
            if p.size != outer + 1:
                raise self.err(g + "/p", f"has {p.size} entries, expected {outer + 1} "
                               f"({'n' if nz == -1 else 'm'} + 1 for {storage.upper()}, nz = {nz})")
            if p[0] != 0:
                raise self.err(g + "/p", f"starts at {p[0]}, expected 0")
            d = np.diff(p)
            if (d < 0).any():
                k = int(np.flatnonzero(d < 0)[0])
                raise self.err(g + "/p", f"decreases at index {k} ({p[k]} -> {p[k + 1]})")
            used = int(p[-1])
            for name, a in (("i", i), ("x", x)):
                if a.size < used:
                    raise self.err(f"{g}/{name}", f"has {a.size} entries, fewer than p[-1] = {used}")
            i, x = i[:used], x[:used]
            self._in_range(g + "/i", i, inner, "row" if nz == -1 else "column")
        else:
            raise self.err(g + "/nz", f"is {nz}: unknown storage (expected >= 0 triplets, -1 CSC, -2 CSR)")
        if nzmax is not None and nzmax < used:
            raise self.err(g + "/nzmax", f"is {nzmax}, less than the {used} entries stored")
        self.check_finite(g + "/x", x)
        with np.errstate(all="ignore"):
            if storage == "triplet":
                A = sp.coo_matrix((x, (i, p)), shape=(m, n)).tocsr()
            elif storage == "csc":
                A = sp.csc_matrix((x, i, p), shape=(m, n)).tocsr()
            else:
                A = sp.csr_matrix((x, i, p), shape=(m, n))
            A.sum_duplicates()
            A.sort_indices()
        if not np.isfinite(A.data).all():
            raise self.err(g + "/x", "duplicate triplets sum to a non-finite value")
        layout = {"m": m, "n": n, "nz": nz, "nzmax": nzmax, "storage": storage, "entries": used,
                  "nnz": int(A.nnz)}
        return A, layout

    def _in_range(self, name: str, idx: np.ndarray, bound: int, what: str) -> None:
        bad = (idx < 0) | (idx >= bound)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise self.err(name, f"{what} index {idx[k]} at position {k} out of range [0, {bound})")

    def info(self, g: str) -> dict:
        grp = self.group(g, required=False)
        if grp is None:
            return {}
        out: dict[str, Any] = {}
        try:
            for key, val in grp.attrs.items():
                v = _scalar_from_hdf5(val)
                if v is not None:
                    out[key] = v
            for key in grp:
                ds = grp[key]
                if not isinstance(ds, h5py.Dataset):
                    continue
                if ds.dtype.kind in "SUO" or h5py.check_string_dtype(ds.dtype) is not None:
                    out[key] = _to_str(ds[()])
                elif ds.dtype.kind in "iufb" and ds.size == 1:
                    out[key] = np.asarray(ds[()]).reshape(-1)[0].item()
        except (OSError, ValueError, TypeError, RuntimeError) as exc:
            raise self.err(g, f"cannot be read: {exc}") from None
        return out

    def sizes(self, kind: str) -> dict[str, int]:
        """Expected lengths of solution arrays, from the integer fields only."""
        if kind == "local":
            m, n = self.shape(_LOCAL + "/W")
            return {"r": n, "u": m}
        m, n = self.shape(_GLOBAL + "/H")
        nv, _ = self.shape(_GLOBAL + "/M")
        return {"r": n, "u": n, "v": nv}

    def solution(self, g: str, sizes: dict[str, int]) -> dict:
        grp = self.group(g)
        out: dict[str, Any] = {}
        for key in _SOLUTION_ARRAYS + ("l",):
            if key == "v" and "v" not in sizes:
                size = None  # a local problem has no v; read whatever is there
            else:
                size = sizes.get(key)
            a = self.floats(f"{g}/{key}", size, required=(key == "r"),
                            against=f"the problem has {size} {key} entries" if size is not None else "")
            if a is not None:
                out[key] = a
        try:
            for key, val in grp.attrs.items():
                v = _scalar_from_hdf5(val)
                if v is not None and key not in out:
                    out[key] = v
        except (OSError, ValueError, TypeError, RuntimeError) as exc:
            raise self.err(g, f"attributes cannot be read: {exc}") from None
        return out


def _to_str(v) -> str:
    if isinstance(v, np.ndarray):
        v = v.reshape(-1)[0] if v.size else b""
    if isinstance(v, (bytes, np.bytes_)):
        return bytes(v).decode("utf-8", errors="replace")
    return str(v)


def _scalar_from_hdf5(val):
    """An HDF5 attribute as a Python scalar (None for arrays of several values)."""
    if isinstance(val, (bytes, np.bytes_, str)):
        return _to_str(val)
    a = np.asarray(val)
    if a.size != 1:
        return None
    v = a.reshape(-1)[0]
    if isinstance(v, (bytes, np.bytes_, str)):
        return _to_str(v)
    return v.item() if isinstance(v, np.generic) else v


class _Open:
    """Open an FCLIB file read-only; turn every way of failing into a FclibError."""

    def __init__(self, path):
        self.src = os.fspath(path)

    def __enter__(self) -> _Reader:
        p = Path(self.src)
        if not p.exists():
            raise _error(self.src, None, "file not found")
        if p.is_dir():
            raise _error(self.src, None, "is a directory, not an FCLIB file")
        try:
            is_h5 = h5py.is_hdf5(p)
        except OSError as exc:
            raise _error(self.src, None, f"cannot be read: {exc}") from None
        if not is_h5:
            raise _error(self.src, None, "not an HDF5 file (no HDF5 signature)")
        try:
            self.f = h5py.File(p, "r")
        except OSError as exc:
            raise _error(self.src, None, f"cannot be opened as HDF5 (truncated or corrupt file?): {exc}") from None
        return _Reader(self.f, self.src)

    def __exit__(self, *exc):
        try:
            self.f.close()
        except Exception:  # closing a corrupt file must not hide the first error
            pass
        return False


_PROBLEM_FIELDS = {"W": "W", "M": "M", "H": "H", "q": "vectors/q", "f": "vectors/f", "w": "vectors/w",
                   "mu": "vectors/mu", "cohesion": "vectors/cohesion", "ids": "vectors/ids"}


def _wrap_problem(src: str, base: str, build):
    """Build the problem object; re-raise its ProblemError as a FclibError naming the HDF5 field."""
    try:
        return build()
    except FclibError:
        raise
    except ProblemError as exc:
        msg = str(exc)
        if msg.startswith(src + ": "):
            msg = msg[len(src) + 2:]
        m = re.match(r"field '(\w+)' (.*)", msg, flags=re.S)
        if m and m.group(1) in _PROBLEM_FIELDS:
            field, what = f"{base}/{_PROBLEM_FIELDS[m.group(1)]}", m.group(2)
        else:
            field, what = base, msg
        raise _error(src, field, what) from exc


def read_problem(path, *, form: str | None = None) -> ContactProblem | GlobalContactProblem:
    """Read the contact problem of an FCLIB file.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.hdf5`` file.
    form : {None, "local", "global"}
        Which problem to read; None reads the one present (an error if both are).

    Returns
    -------
    ContactProblem or GlobalContactProblem
        Local from ``/fclib_local`` (W, q, mu), global from ``/fclib_global``
        (M, H, f, w, mu); plus the lcpgrain extensions ``vectors/cohesion`` and
        ``vectors/ids`` when present. ``info`` holds the info group's strings and
        scalar attributes; ``source`` is ``os.fspath(path)``.

    Raises
    ------
    FclibError
        Missing or non-HDF5 file, no FCLIB group, spacedim other than 3, sizes that
        disagree, indices out of range, strings where numbers belong, non-finite
        values, negative mu or cohesion, an unknown matrix storage.

    Warns
    -----
    UserWarning
        When M is stored as its upper triangle only and is symmetrised.
    """
    with _Open(path) as rd:
        kind = rd.form(form)
        return _read_local(rd) if kind == "local" else _read_global(rd)


def _read_contact_vectors(rd: _Reader, base: str, m: int):
    mu = rd.floats(base + "/vectors/mu", m, against=f"one per contact, {m} contacts")
    rd.nonnegative(base + "/vectors/mu", mu, "friction coefficient")
    c = rd.floats(base + "/vectors/cohesion", m, required=False, against=f"one per contact, {m} contacts")
    if c is not None:
        rd.nonnegative(base + "/vectors/cohesion", c, "cohesion")
    ids = rd.ints(base + "/vectors/ids", required=False)
    if ids is not None and ids.size != m:
        raise rd.err(base + "/vectors/ids", f"has {ids.size} entries, expected {m} (one per contact)")
    return mu, c, ids


def _read_local(rd: _Reader) -> ContactProblem:
    base = _LOCAL
    rd.spacedim(base)
    W, _ = rd.matrix(base + "/W")
    nr, nc = W.shape
    if nr != nc:
        raise rd.err(base + "/W/n", f"W is {nr} x {nc}, expected a square matrix")
    if nr % 3:
        raise rd.err(base + "/W/m", f"W has {nr} rows, not a multiple of spacedim 3")
    m = nr // 3
    q = rd.floats(base + "/vectors/q", nr, against=f"W is {nr} x {nc}")
    mu, c, ids = _read_contact_vectors(rd, base, m)
    info = rd.info(base + "/info")
    return _wrap_problem(rd.src, base, lambda: ContactProblem(W, q, mu, c, ids, info=info, source=rd.src))


def _read_global(rd: _Reader) -> GlobalContactProblem:
    base = _GLOBAL
    rd.spacedim(base)
    M, _ = rd.matrix(base + "/M")
    H, _ = rd.matrix(base + "/H")
    if M.shape[0] != M.shape[1]:
        raise rd.err(base + "/M/n", f"M is {M.shape[0]} x {M.shape[1]}, expected a square matrix")
    f = rd.floats(base + "/vectors/f")
    n = M.shape[0]
    if f.size != n:
        raise rd.err(base + "/vectors/f", f"has {f.size} entries but {base}/M is {n} x {n}")
    if H.shape[0] != n:
        raise rd.err(base + "/H/m", f"H has {H.shape[0]} rows but {base}/M is {n} x {n} "
                     f"and {base}/vectors/f has {f.size} entries (H is stored dofs x contact rows)")
    if H.shape[1] % 3:
        raise rd.err(base + "/H/n", f"H has {H.shape[1]} columns, not a multiple of spacedim 3")
    w = rd.floats(base + "/vectors/w", H.shape[1], against=f"{base}/H is {H.shape[0]} x {H.shape[1]}")
    m = H.shape[1] // 3
    mu, c, ids = _read_contact_vectors(rd, base, m)
    info = rd.info(base + "/info")
    M, _sym = GlobalContactProblem.symmetrise_upper(M, name=base + "/M", source=rd.src)
    return _wrap_problem(rd.src, base,
                         lambda: GlobalContactProblem(M, H, f, w, mu, c, ids, info=info, source=rd.src))


def read_solution(path, *, form: str | None = None) -> dict | None:
    """Read ``/solution`` of an FCLIB file.

    Returns
    -------
    dict or None
        None when the file has no ``/solution`` group. Otherwise the arrays found,
        ``"r"`` (always), ``"u"``, ``"v"`` (global problems), ``"l"`` (rare), each
        checked against the problem's sizes, plus the group's scalar HDF5 attributes
        as further keys (``"method"``, ``"error"``, ``"iterations"``, ...). The
        solution groups of the shared Siconos files hold r = 0: placeholders.

    Raises
    ------
    FclibError
        As :func:`read_problem`, and when an array has the wrong length, holds
        non-numbers or non-finite values, or r is missing.
    """
    with _Open(path) as rd:
        kind = rd.form(form)
        sizes = rd.sizes(kind)
        if rd.group("/solution", required=False) is None:
            return None
        return rd.solution("/solution", sizes)


def read_guesses(path, *, form: str | None = None) -> list[dict]:
    """Read the initial guesses ``/guesses/1``, ``/guesses/2``, ... of an FCLIB file.

    Returns
    -------
    list of dict
        One dict per guess, as :func:`read_solution`; empty when there is no
        ``/guesses`` group. ``/guesses/number_of_guesses`` gives the count; without
        it the numbered subgroups are read in order.
    """
    with _Open(path) as rd:
        kind = rd.form(form)
        sizes = rd.sizes(kind)
        grp = rd.group("/guesses", required=False)
        if grp is None:
            return []
        k = rd.int_scalar("/guesses/number_of_guesses", required=False)
        if k is None:
            k = 0
            while str(k + 1) in grp:
                k += 1
        if k < 0:
            raise rd.err("/guesses/number_of_guesses", f"is negative ({k})")
        return [rd.solution(f"/guesses/{j}", sizes) for j in range(1, k + 1)]


def describe_file(path, *, form: str | None = None) -> dict:
    """The layout of an FCLIB file, without building the problem.

    Returns
    -------
    dict
        ``form`` ("local"/"global"), ``matrices``: for each of W or M, H a dict with
        ``m, n, nz, nzmax, storage`` ("triplet"/"csc"/"csr"), ``entries`` (stored),
        ``nnz`` (after summing duplicates) and ``upper_triangle`` (every entry has
        row <= column and one at least row < column); ``contacts``; ``dofs`` (global);
        ``solution`` (bool); ``guesses`` (count); ``extensions`` (lcpgrain vectors found).
    """
    with _Open(path) as rd:
        kind = rd.form(form)
        base = _LOCAL if kind == "local" else _GLOBAL
        names = ("W",) if kind == "local" else ("M", "H")
        mats = {}
        for name in names:
            A, lay = rd.matrix(f"{base}/{name}")
            C = A.tocoo()
            lay["upper_triangle"] = bool(C.nnz and (C.row <= C.col).all() and (C.row < C.col).any())
            mats[name] = lay
        out = {"form": kind, "matrices": mats}
        if kind == "local":
            out["contacts"] = mats["W"]["m"] // 3
        else:
            out["contacts"] = mats["H"]["n"] // 3
            out["dofs"] = mats["M"]["n"]
        out["solution"] = rd.group("/solution", required=False) is not None
        g = rd.group("/guesses", required=False)
        out["guesses"] = 0 if g is None else (rd.int_scalar("/guesses/number_of_guesses", required=False)
                                              or sum(1 for k in g if k.isdigit()))
        vec = rd.group(base + "/vectors")
        out["extensions"] = sorted(k for k in ("cohesion", "ids") if k in vec)
        return out


# --------------------------------------------------------------------------- writing


def _int32(value: int, src: str, field: str) -> np.ndarray:
    if not (-_INT32_MAX - 1 <= value <= _INT32_MAX):
        raise _error(src, field, f"value {value} does not fit in FCLIB's int32")
    return np.array([value], dtype=np.int32)


def _index32(a: np.ndarray, src: str, field: str) -> np.ndarray:
    if a.size and (a.max() > _INT32_MAX or a.min() < 0):
        raise _error(src, field, "indices do not fit in FCLIB's int32")
    return np.ascontiguousarray(a, dtype=np.int32)


def _matrix_plan(A: sp.csr_matrix, storage: str, src: str, g: str) -> dict[str, np.ndarray]:
    """The datasets of one FCLIB matrix group, from a canonical CSR matrix."""
    m, n = A.shape
    if storage == "csr":
        p, i, x, nz = A.indptr, A.indices, A.data, -2
    elif storage == "csc":
        C = A.tocsc()
        C.sort_indices()
        p, i, x, nz = C.indptr, C.indices, C.data, -1
    else:  # triplets, in row-major (CSR) order
        p = A.indices                                        # columns
        i = np.repeat(np.arange(m, dtype=np.int64), np.diff(A.indptr))  # rows
        x, nz = A.data, int(A.nnz)
    nnz = int(x.size)
    return {
        "nzmax": _int32(nnz, src, g + "/nzmax"),
        "m": _int32(m, src, g + "/m"),
        "n": _int32(n, src, g + "/n"),
        "nz": _int32(nz, src, g + "/nz"),
        "p": _index32(np.asarray(p), src, g + "/p"),
        "i": _index32(np.asarray(i), src, g + "/i"),
        "x": np.ascontiguousarray(x, dtype=np.float64),
    }


def _check_scalar_attrs(attrs: Mapping, src: str, g: str) -> dict:
    out = {}
    for key, val in attrs.items():
        if val is None:
            continue  # None means "no value": nothing is written
        if not isinstance(key, str) or not key or "/" in key:
            raise _error(src, g, f"attribute name {key!r} must be a non-empty string without '/'")
        if isinstance(val, np.generic):
            val = val.item()
        if isinstance(val, bytes):
            val = val.decode("utf-8", errors="replace")
        if not isinstance(val, (str, bool, int, float)):
            raise _error(src, f"{g}@{key}", f"must be a scalar (str, int, float, bool), got {type(val).__name__}")
        if isinstance(val, int) and not isinstance(val, bool) and not (-2**63 <= val < 2**63):
            raise _error(src, f"{g}@{key}", f"integer {val} does not fit in int64")
        out[key] = val
    return out


def _vector_in(value, size: int, src: str, field: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise _error(src, field, f"is not numeric: {exc}") from None
    if a.ndim > 1:
        raise _error(src, field, f"must be a vector, got shape {a.shape}")
    a = np.ascontiguousarray(a.reshape(-1))
    if a.size != size:
        raise _error(src, field, f"has {a.size} entries, expected {size}")
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _error(src, field, f"has a non-finite value {a[k]} at index {k}")
    return a


def _solution_plan(problem, sol, extra_attrs, src: str, g: str) -> tuple[dict, dict]:
    if not isinstance(sol, Mapping):
        raise _error(src, g, f"must be a dict of arrays, got {type(sol).__name__}")
    is_global = isinstance(problem, GlobalContactProblem)
    sizes = {"r": 3 * problem.m, "u": 3 * problem.m}
    if is_global:
        sizes["v"] = problem.n
    arrays: dict[str, np.ndarray] = {}
    attrs: dict[str, Any] = {}
    for key, val in sol.items():
        if key in _SOLUTION_ARRAYS:
            if key == "v" and not is_global:
                raise _error(src, f"{g}/v", "a local problem has no v (body velocities)")
            if val is not None:
                arrays[key] = _vector_in(val, sizes[key], src, f"{g}/{key}")
        elif key == "l":
            raise _error(src, f"{g}/l", "multipliers l are not supported (no G or R in lcpgrain problems)")
        else:
            attrs[key] = val
    attrs.update(extra_attrs or {})
    attrs = _check_scalar_attrs(attrs, src, g)
    if "r" not in arrays:
        raise _error(src, f"{g}/r", "is missing: a solution needs the reactions r")
    # fclib's C reader reads every array the form has (r, u; v for global): complete them
    if is_global:
        if "v" not in arrays:
            arrays["v"] = _vector_in(problem.velocity(arrays["r"]), sizes["v"], src, f"{g}/v")
        if "u" not in arrays:
            arrays["u"] = _vector_in(problem.H.T @ arrays["v"] + problem.w, sizes["u"], src, f"{g}/u")
    elif "u" not in arrays:
        arrays["u"] = _vector_in(problem.velocity(arrays["r"]), sizes["u"], src, f"{g}/u")
    return arrays, attrs


def _info_plan(info: Mapping, src: str, g: str) -> tuple[dict[str, str], dict[str, Any]]:
    strings, scalars = {}, {}
    for key, val in info.items():
        if not isinstance(key, str) or not key or "/" in key or key == ".":
            raise _error(src, g, f"info key {key!r} must be a non-empty string without '/'")
        if isinstance(val, bytes):
            val = val.decode("utf-8", errors="replace")
        if isinstance(val, str):
            if "\x00" in val:
                raise _error(src, f"{g}/{key}", "string contains a NUL character")
            strings[key] = val
        else:
            scalars[key] = val
    scalars = _check_scalar_attrs(scalars, src, g)
    return strings, scalars


def _write_string(group: h5py.Group, name: str, text: str) -> None:
    """A scalar fixed-length NUL-terminated string, as H5LTmake_dataset_string writes."""
    b = text.encode("utf-8")
    tid = h5py.h5t.C_S1.copy()
    tid.set_size(len(b) + 1)
    tid.set_strpad(h5py.h5t.STR_NULLTERM)
    tid.set_cset(h5py.h5t.CSET_ASCII if b.isascii() else h5py.h5t.CSET_UTF8)
    space = h5py.h5s.create(h5py.h5s.SCALAR)
    dsid = h5py.h5d.create(group.id, name.encode("utf-8"), tid, space)
    dsid.write(h5py.h5s.ALL, h5py.h5s.ALL, np.array(b + b"\x00", dtype=f"S{len(b) + 1}"), mtype=tid)


def _write_attrs(obj, attrs: Mapping) -> None:
    for key, val in attrs.items():
        if isinstance(val, bool):
            obj.attrs[key] = np.bool_(val)
        elif isinstance(val, int):
            obj.attrs[key] = np.int64(val)
        elif isinstance(val, float):
            obj.attrs[key] = np.float64(val)
        else:
            obj.attrs[key] = val  # str: variable-length UTF-8


def _emit(f: h5py.File, plan: dict) -> None:
    """Write a plan: {hdf5 path: array | ("string", text) | ("attrs", dict)}."""
    for path, item in plan.items():
        parent, _, name = path.rpartition("/")
        grp = f.require_group(parent) if parent else f
        if isinstance(item, tuple) and item[0] == "string":
            _write_string(grp, name, item[1])
        elif isinstance(item, tuple) and item[0] == "attrs":
            _write_attrs(f.require_group(path), item[1])
        else:
            grp.create_dataset(name, data=item)


def _problem_plan(problem, storage: str, src: str) -> dict:
    plan: dict[str, Any] = {}
    if isinstance(problem, ContactProblem):
        base = _LOCAL
        plan[base + "/spacedim"] = np.array([3], dtype=np.int32)
        for k, v in _matrix_plan(problem.W, storage, src, base + "/W").items():
            plan[f"{base}/W/{k}"] = v
        plan[base + "/vectors/q"] = np.ascontiguousarray(problem.q, dtype=np.float64)
    else:
        base = _GLOBAL
        plan[base + "/spacedim"] = np.array([3], dtype=np.int32)
        for name, A in (("M", problem.M), ("H", problem.H)):
            for k, v in _matrix_plan(A, storage, src, f"{base}/{name}").items():
                plan[f"{base}/{name}/{k}"] = v
        plan[base + "/vectors/f"] = np.ascontiguousarray(problem.f, dtype=np.float64)
        plan[base + "/vectors/w"] = np.ascontiguousarray(problem.w, dtype=np.float64)
    plan[base + "/vectors/mu"] = np.ascontiguousarray(problem.mu, dtype=np.float64)
    if problem.cohesion is not None:
        plan[base + "/vectors/cohesion"] = np.ascontiguousarray(problem.cohesion, dtype=np.float64)
    if problem.ids is not None:
        plan[base + "/vectors/ids"] = np.ascontiguousarray(problem.ids, dtype=np.int64)
    strings, scalars = _info_plan(problem.info, src, base + "/info")
    for k, s in strings.items():
        plan[f"{base}/info/{k}"] = ("string", s)
    if scalars:
        plan[base + "/info"] = ("attrs", scalars)
    return plan


def write_problem(path, problem: ContactProblem | GlobalContactProblem, solution: Mapping | None = None,
                  guesses: Sequence[Mapping] | None = None, attrs: Mapping | None = None, *,
                  storage: str | None = None) -> Path:
    """Write a contact problem (and optionally a solution and initial guesses) as FCLIB HDF5.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; replaced atomically (temporary file in the same folder, renamed
        into place when complete). Its folder must exist.
    problem : ContactProblem or GlobalContactProblem
        Written to ``/fclib_local`` or ``/fclib_global`` (layout in the module doc),
        with ``info``: str values as FCLIB info strings, int/float/bool values as
        attributes of the info group; cohesion and ids as lcpgrain extension vectors.
    solution : dict or None
        ``{"r": (3m,), "u": (3m,), "v": (n,) global only}``; ``r`` is required. fclib's
        C reader expects every array of the form, so a missing ``u`` (and ``v`` for a
        global problem) is computed from r: u = W r + q, or v = M^-1 (f + H r) and
        u = H^T v + w. Other keys with scalar values are written as HDF5 attributes of
        ``/solution`` (so ``write_problem(p2, prob, read_solution(p1))`` copies them).
    guesses : sequence of dict or None
        Initial guesses, each like ``solution``; written as ``/guesses/1``, ... with
        ``/guesses/number_of_guesses``.
    attrs : dict or None
        Scalar attributes of ``/solution`` (str, int, float, bool, numpy scalars), e.g.
        ``method``, ``error``, ``error_q``, ``iterations``, ``wall_s``; they override
        same-named keys of ``solution``; None values are left out. Requires ``solution``.
    storage : {"csr", "csc", "triplet"} or None
        Matrix storage; None means CSR for W (local) and triplets for M and H (global).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    FclibError
        On a bad argument (wrong type, sizes, non-finite values, unknown storage,
        non-scalar attributes, missing folder) or a failed write; nothing is left
        behind and an existing target is unchanged.
    """
    src = os.fspath(path)
    target = Path(src)
    if not isinstance(problem, (ContactProblem, GlobalContactProblem)):
        raise _error(src, None, f"problem must be a ContactProblem or GlobalContactProblem, "
                     f"got {type(problem).__name__}")
    if storage is None:
        storage = "csr" if isinstance(problem, ContactProblem) else "triplet"
    if storage not in STORAGES:
        raise _error(src, None, f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
    if attrs and solution is None:
        raise _error(src, "/solution", "attrs given without a solution")
    plan = _problem_plan(problem, storage, src)
    if solution is not None:
        arrays, sattrs = _solution_plan(problem, solution, attrs, src, "/solution")
        for k, v in arrays.items():
            plan[f"/solution/{k}"] = v
        if sattrs:
            plan["/solution"] = ("attrs", sattrs)
    if guesses is not None:
        if isinstance(guesses, Mapping) or not isinstance(guesses, Sequence):
            raise _error(src, "/guesses", f"must be a list of dicts, got {type(guesses).__name__}")
        plan["/guesses/number_of_guesses"] = _int32(len(guesses), src, "/guesses/number_of_guesses")
        for j, gs in enumerate(guesses, start=1):
            arrays, gattrs = _solution_plan(problem, gs, None, src, f"/guesses/{j}")
            for k, v in arrays.items():
                plan[f"/guesses/{j}/{k}"] = v
            if gattrs:
                plan[f"/guesses/{j}"] = ("attrs", gattrs)
    folder = target.parent
    if not folder.is_dir():
        raise _error(src, None, f"folder {str(folder)!r} does not exist")
    if target.is_dir():
        raise _error(src, None, "is a directory")
    tmp = folder / f".{target.name}.{uuid.uuid4().hex[:12]}.tmp"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umask applies
        os.close(fd)
    except OSError as exc:
        raise _error(src, None, f"cannot create a temporary file in {str(folder)!r}: {exc}") from None
    try:
        # built in memory, written by Python (see lcpgrain.io._atomic: a full disk crashed h5py)
        with h5py.File(tmp, "w", driver="core", backing_store=False) as f:
            _emit(f, plan)
            if "solution" in f:  # a solved problem: what the solution was computed with
                f.attrs["environment"] = environment_json()
            f.flush()
            image = f.id.get_file_image()
        write_bytes_durably(tmp, image)
        os.replace(tmp, target)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise _error(src, None, f"write failed, target left unchanged: {exc}") from exc
        raise
    return target
