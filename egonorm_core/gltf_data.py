"""glTF 2.0 containers and accessors: a file's JSON and buffers into numpy arrays.

Load-time only (a path is read once, like :mod:`egonorm_core.bvh`). The document model is
pygltflib's; this module adds what it leaves to the caller: the GLB/JSON decision by content
(``.vrm`` files are GLB), buffer bytes from the GLB chunk, a data URI or a file next to the
``.gltf``, and typed, strided, normalized accessor reads (glTF 2.0 spec section 3.6).
Every error is a :class:`GltfError` whose one-line message starts with the file name.
"""

from __future__ import annotations

import base64
import os
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np
import pygltflib
from numpy.typing import NDArray

#: componentType -> numpy dtype (little-endian)
_DTYPES: dict[int, str] = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4",
                           5126: "<f4"}
#: accessor type -> components per element
_WIDTH: dict[str, int] = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9,
                          "MAT4": 16}
#: normalized integer -> float divisor (spec 3.11)
_NORM: dict[str, float] = {"<i1": 127.0, "<u1": 255.0, "<i2": 32767.0, "<u2": 65535.0}


class GltfError(ValueError):
    """An avatar file cannot be used; the one-line message names the file and the problem."""


class GltfDocument:
    """A parsed glTF file with its buffers resolved.

    Args:
        path: a ``.gltf`` (JSON), ``.glb`` or ``.vrm`` (GLB) file.

    Raises:
        GltfError: missing, unreadable or malformed file, or a buffer that cannot be read.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.name = str(path)
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            raise GltfError(f"{self.name}: no such file") from None
        except OSError as e:
            raise GltfError(f"{self.name}: cannot read: {e.strerror or e}") from None
        try:
            if data[:4] == b"glTF":
                gltf = pygltflib.GLTF2.load_from_bytes(data)
            else:
                gltf = pygltflib.GLTF2.gltf_from_json(data.decode("utf-8"))
        except Exception as e:  # pygltflib raises json, struct, KeyError, ... on bad input
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise GltfError(f"{self.name}: not a valid glTF 2.0 / GLB file ({msg})") from None
        if gltf is None or not isinstance(gltf, pygltflib.GLTF2):
            raise GltfError(f"{self.name}: not a valid glTF 2.0 / GLB file (no JSON chunk)")
        version = str(getattr(gltf.asset, "version", "") or "")
        if not version.startswith("2."):
            raise GltfError(f"{self.name}: asset.version {version!r}: expected glTF 2.x")
        self.gltf = gltf
        self._buffers: dict[int, bytes] = {}

    # ------------------------------------------------------------------ errors
    def error(self, what: str) -> GltfError:
        """A :class:`GltfError` for this file."""
        return GltfError(f"{self.name}: {what}")

    # ------------------------------------------------------------------ JSON helpers
    def extensions(self) -> dict[str, Any]:
        """The top-level ``extensions`` object (empty when absent)."""
        ext = self.gltf.extensions
        return ext if isinstance(ext, dict) else {}

    def item(self, kind: str, index: Any, where: str) -> Any:
        """``gltf.<kind>[index]`` with a one-line error when the index is invalid."""
        seq = getattr(self.gltf, kind) or []
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(seq):
            raise self.error(f"{where}: {kind} index {index!r} out of range "
                             f"(the file has {len(seq)} {kind})")
        return seq[index]

    # ------------------------------------------------------------------ buffers
    def buffer(self, index: int) -> bytes:
        """The bytes of ``buffers[index]`` (GLB chunk, data URI or a file beside the .gltf)."""
        if index in self._buffers:
            return self._buffers[index]
        buf = self.item("buffers", index, f"buffers[{index}]")
        uri = buf.uri
        if uri is None:
            data = self.gltf.binary_blob()
            if data is None:
                raise self.error(f"buffers[{index}] has no uri and the file has no GLB binary "
                                 "chunk")
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1], validate=False)
            except (IndexError, ValueError):
                raise self.error(f"buffers[{index}]: malformed data URI") from None
        else:
            rel = urllib.parse.unquote(uri)
            target = self.path.parent / rel
            try:
                data = target.read_bytes()
            except OSError:
                raise self.error(f"buffers[{index}]: cannot read {rel!r} beside the file"
                                 ) from None
        if len(data) < int(buf.byteLength or 0):
            raise self.error(f"buffers[{index}] has {len(data)} bytes, byteLength says "
                             f"{buf.byteLength}")
        self._buffers[index] = data
        return data

    def accessor(self, index: Any, where: str) -> NDArray[Any]:
        """Accessor ``index`` as an array ``(count, width)`` (or ``(count, n, n)`` for
        matrices, column-major as stored): floats for float or normalized accessors, else
        its integer type.

        Raises:
            GltfError: bad index, unknown component type, out-of-range view, sparse storage.
        """
        acc = self.item("accessors", index, where)
        label = f"{where} (accessors[{index}])"
        dtype = _DTYPES.get(acc.componentType)
        width = _WIDTH.get(str(acc.type))
        if dtype is None or width is None:
            raise self.error(f"{label}: componentType {acc.componentType} / type {acc.type!r} "
                             "is not a glTF 2.0 accessor format")
        if acc.sparse is not None:
            raise self.error(f"{label}: sparse accessors are not supported")
        count = int(acc.count or 0)
        item_size = np.dtype(dtype).itemsize * width
        if acc.bufferView is None:
            out = np.zeros((count, width), dtype=dtype)
        else:
            view = self.item("bufferViews", acc.bufferView, label)
            data = self.buffer(int(view.buffer))
            start = int(view.byteOffset or 0) + int(acc.byteOffset or 0)
            stride = int(view.byteStride or 0) or item_size
            end = start + (stride * (count - 1) + item_size if count else 0)
            view_end = int(view.byteOffset or 0) + int(view.byteLength or 0)
            if end > min(view_end, len(data)) or start < 0:
                raise self.error(f"{label}: {count} elements need bytes {start}..{end}, beyond "
                                 f"its bufferView (ends at {view_end})")
            if stride == item_size:
                out = np.frombuffer(data, dtype=dtype, count=count * width, offset=start)
                out = out.reshape(count, width)
            else:
                rows = np.lib.stride_tricks.as_strided(
                    np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start),
                    shape=(count, item_size), strides=(stride, 1))
                out = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
        result: NDArray[Any]
        if dtype == "<f4":
            result = out.astype(np.float64)
        elif acc.normalized:
            result = np.maximum(out.astype(np.float64) / _NORM[dtype], -1.0)
        else:
            result = out.copy()
        if str(acc.type).startswith("MAT"):
            n = int(round(width ** 0.5))
            result = result.reshape(count, n, n).transpose(0, 2, 1)  # column-major -> rows
        return result


def node_local_matrix(node: Any) -> NDArray[np.float64]:
    """The 4x4 local transform of a pygltflib node (``matrix`` or T * R * S; rotation is
    ``(x, y, z, w)`` in glTF)."""
    if node.matrix is not None and len(node.matrix) == 16:
        m = np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
        if not np.allclose(m, np.eye(4)):
            return m
    t = np.asarray(node.translation if node.translation is not None else (0, 0, 0), float)
    x, y, z, w = (node.rotation if node.rotation is not None else (0.0, 0.0, 0.0, 1.0))
    n = (x * x + y * y + z * z + w * w) ** 0.5 or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    s = np.asarray(node.scale if node.scale is not None else (1, 1, 1), float)
    m = np.eye(4)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = t
    return m
