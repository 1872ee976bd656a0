"""Moving a job's run folder between machines that share no filesystem: pack, rewrite paths, unpack atomically.

A job run away from the driver (:mod:`fv_sb3.launch.ray_tasks`) works in a temporary folder of its node and
sends its whole folder back as bytes (:func:`pack_folder`, an uncompressed tar: the models inside are
already zip files). Before packing, :func:`rewrite_paths` replaces the temporary folder's path by the
driver's folder wherever the run records it (``config.yml``, ``result.json``, ``command.txt``, the
hyperparameter table in the TensorBoard events), so the folder reads as if the job had run in place.
The driver writes it with :func:`unpack_folder`: extracted next to its target, then renamed into place,
so a kill at any moment leaves the old folder or the new one (a rerun skips or redoes the job).
"""

from __future__ import annotations

import io
import os
import shutil
import struct
import tarfile
from collections.abc import Mapping
from pathlib import Path

__all__ = ["TEXT_SUFFIXES", "pack_folder", "rewrite_event_file", "rewrite_paths", "unpack_folder"]

TEXT_SUFFIXES = (".json", ".jsonl", ".yml", ".yaml", ".txt", ".csv", ".md")
"""Files whose paths :func:`rewrite_paths` replaces as text."""
EVENTS_PREFIX = "events.out.tfevents."
"""TensorBoard event files (TFRecord framing, rewritten record by record)."""


def _members(folder: Path) -> list[Path]:
    """The files and folders below ``folder`` in a fixed order, without the atomic writers' leftovers."""
    out = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name.startswith(".") and p.name.endswith(".tmp"):
            continue
        out.append(p)
    return out


def pack_folder(folder: str | Path) -> bytes:
    """The content of ``folder`` (files and sub-folders, paths relative to it) as tar bytes.

    :raises FileNotFoundError: ``folder`` is not a folder
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder: nothing to pack")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for p in _members(folder):
            tar.add(p, arcname=str(p.relative_to(folder)), recursive=False)
    return buf.getvalue()


def unpack_folder(data: bytes, dest: str | Path) -> Path:
    """Write the folder packed in ``data`` as ``dest``, replacing what ``dest`` held, atomically.

    The archive is extracted into a hidden sibling of ``dest`` first (members leaving the folder are
    refused), then renamed into place: a reader, or a rerun after kill -9, sees the old folder or the
    new one. A hidden sibling left by a kill is removed by the next unpack of the same ``dest``.

    :raises tarfile.TarError: ``data`` is not a tar archive, or a member points outside the folder
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = dest.with_name(f".{dest.name}.{os.getpid()}.unpack")
    old = dest.with_name(f".{dest.name}.{os.getpid()}.old")
    for leftover in dest.parent.glob(f".{dest.name}.*.unpack"):
        shutil.rmtree(leftover, ignore_errors=True)
    for leftover in dest.parent.glob(f".{dest.name}.*.old"):
        shutil.rmtree(leftover, ignore_errors=True)
    try:
        staging.mkdir()
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as tar:
            tar.extractall(staging, filter="data")
        if dest.exists():
            os.replace(dest, old)
        os.replace(staging, dest)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return dest


# ---- paths recorded in the files -----------------------------------------------------------------


def _replace_all(data: bytes, mapping: Mapping[bytes, bytes]) -> bytes:
    for a, b in mapping.items():
        data = data.replace(a, b)
    return data


def _masked_crc(data: bytes) -> int:
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c  # the events' own checksum

    return int(masked_crc32c(data))


def _repeated(fd) -> bool:
    """Whether the protobuf field ``fd`` is repeated (``is_repeated`` in protobuf >= 6, ``label`` before)."""
    flag = getattr(fd, "is_repeated", None)
    return bool(flag) if flag is not None else fd.label == fd.LABEL_REPEATED


def _rewrite_message(msg, mapping: Mapping[bytes, bytes]) -> bool:
    """Replace the paths in every string and bytes field of the protobuf ``msg``, recursively; True if any changed."""
    changed = False
    for fd, value in msg.ListFields():
        repeated = _repeated(fd)
        if fd.type == fd.TYPE_MESSAGE:
            if repeated:
                items = value.values() if hasattr(value, "values") and callable(value.values) else value
                for item in items:
                    changed |= _rewrite_message(item, mapping)
            else:
                changed |= _rewrite_message(value, mapping)
        elif fd.type in (fd.TYPE_STRING, fd.TYPE_BYTES):
            text = fd.type == fd.TYPE_STRING
            values = list(value) if repeated else [value]
            raw = [v.encode("utf-8") if text else v for v in values]
            new = [_replace_all(v, mapping) for v in raw]
            if new != raw:
                changed = True
                decoded = [v.decode("utf-8") if text else v for v in new]
                if repeated:
                    del value[:]
                    value.extend(decoded)
                else:
                    setattr(msg, fd.name, decoded[0])
    return changed


def rewrite_event_file(path: str | Path, mapping: Mapping[str, str]) -> bool:
    """Replace the paths ``mapping`` names in a TensorBoard event file, record by record (checksums redone).

    Records without a path stay byte for byte as they were.

    :return: whether the file changed
    """
    from tensorboard.compat.proto import event_pb2  # TensorBoard is a training dependency

    path = Path(path)
    data = path.read_bytes()
    keys = {a.encode(): b.encode() for a, b in mapping.items()}
    if not any(k in data for k in keys):
        return False
    out, pos, changed = bytearray(), 0, False
    while pos + 12 <= len(data):
        (length,) = struct.unpack("<Q", data[pos:pos + 8])
        record = data[pos + 12:pos + 12 + length]
        end = pos + 12 + length + 4
        if any(k in record for k in keys):
            event = event_pb2.Event.FromString(record)
            if _rewrite_message(event, keys):
                record = event.SerializeToString()
                changed = True
        header = struct.pack("<Q", len(record))
        out += header + struct.pack("<I", _masked_crc(header)) + record + struct.pack("<I", _masked_crc(record))
        pos = end
    out += data[pos:]
    if changed:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(bytes(out))
        os.replace(tmp, path)
    return changed


def rewrite_paths(folder: str | Path, mapping: Mapping[str, str]) -> list[Path]:
    """Replace each path ``a`` of ``mapping`` by ``b`` in the text files and TensorBoard events below ``folder``.

    For a job that ran in a temporary folder: its files then record the driver's folder instead.
    The keys should be unique strings (a temporary folder's absolute path); longer keys are replaced first.

    :return: the files changed
    """
    ordered = dict(sorted(mapping.items(), key=lambda kv: -len(kv[0])))
    keys = {a.encode(): b.encode() for a, b in ordered.items()}
    changed = []
    for p in _members(Path(folder)):
        if not p.is_file():
            continue
        if p.name.startswith(EVENTS_PREFIX):
            if rewrite_event_file(p, ordered):
                changed.append(p)
        elif p.suffix in TEXT_SUFFIXES:
            data = p.read_bytes()
            new = _replace_all(data, keys)
            if new != data:
                tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
                tmp.write_bytes(new)
                os.replace(tmp, p)
                changed.append(p)
    return changed
