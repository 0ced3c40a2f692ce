"""Reading MCAP files for the mcap source: the channels a file has (from its summary, or from its records when it
was cut short before the summary), slamkit's metadata, the choice of topics, and images decoded from messages."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from slamkit.plugin import SourceError
from slamkit.plugin.sources import CALIBRATION_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, decode_image

__all__ = ["Damaged", "choose_topics", "decode_color", "decode_depth_m", "read_channels", "read_messages", "read_metadata",
           "stamp_s"]

#: records read from a file without a summary before its channel list is taken as whole
CHANNEL_SCAN_RECORDS = 20000
IMAGES = ("Image", "CompressedImage", "RawImage")
CALIBRATIONS = ("CameraCalibration", "CameraInfo")


def stamp_s(msg: Any, log_time_ns: int) -> float:
    """A message's own stamp (foxglove ``timestamp`` or ROS ``header.stamp``), else its log time, in seconds."""
    ts = getattr(msg, "timestamp", None)
    if ts is None:
        ts = getattr(getattr(msg, "header", None), "stamp", None)
        if ts is not None:
            return float(ts.sec + ts.nanosec * 1e-9)
        return log_time_ns * 1e-9
    return float(ts.seconds + ts.nanos * 1e-9)


class Damaged(Exception):
    """The file cannot be read on from here (its message says why)."""


def read_messages(path: Path, topics: list[str], damage: list[str]) -> Iterator[tuple[str, float, Any]]:
    """(topic, stamp, decoded message or None where it cannot be decoded) of ``topics`` in the file's order.

    Record by record, so that everything before a damaged spot is read; a chunk whose contents are damaged (its
    CRC) is passed over, said in ``damage``, and what follows it is read; damage to the record stream itself
    (a file cut short, a broken record header) ends it with ``Damaged``."""
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

    factories = [ProtobufDecoders(), Ros2Decoders()]
    schemas, channels = _summary_records(path)  # the summary repeats them: a damaged first chunk loses no channel
    decoders: dict[int, Any] = {}

    def decoder(channel: Channel) -> Any:
        if channel.id not in decoders:
            schema = schemas.get(channel.schema_id)
            found = (f.decoder_for(channel.message_encoding, schema) for f in factories)
            decoders[channel.id] = next((d for d in found if d is not None), None)
            if decoders[channel.id] is None:
                raise SourceError(f"{path}: topic {channel.topic} is {channel.message_encoding} "
                                  f"{schema.name if schema else 'without a schema'}, which slamkit cannot decode")
        return decoders[channel.id]

    def message(record: Message) -> tuple[str, float, Any] | None:
        channel = channels.get(record.channel_id)
        if channel is None or channel.topic not in topics:
            return None
        try:
            decoded = decoder(channel)(record.data)
        except SourceError:
            raise
        except Exception:  # a damaged message: its frame is lost, the rest is read
            return channel.topic, record.log_time * 1e-9, None
        return channel.topic, stamp_s(decoded, record.log_time), decoded

    with open(path, "rb") as fh:
        stream = StreamReader(fh, skip_magic=False, emit_chunks=True, record_size_limit=path.stat().st_size)
        records = iter(stream.records)
        while True:
            try:
                record = next(records, None)
            except Exception as exc:  # truncated or broken record: what came before it stands
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                raise Damaged(f"{type(exc).__name__}: {first}") from None
            if record is None or isinstance(record, Footer):
                return
            inner: list[Any] = [record]
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:
                    damage.append(f"the messages logged from {record.message_start_time * 1e-9:.6f} to "
                                  f"{record.message_end_time * 1e-9:.6f} s are damaged ({type(exc).__name__}) and lost")
                    continue
            for rec in inner:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message) and (out := message(rec)) is not None:
                    yield out


def _summary_records(path: Path) -> tuple[dict[int, Any], dict[int, Any]]:
    """The schemas and channels of the file's summary section (none when it has none or it is damaged)."""
    from mcap.reader import SeekingReader

    try:
        with open(path, "rb") as fh:
            summary = SeekingReader(fh, validate_crcs=True).get_summary()
    except Exception:  # cut short or damaged: the records declare them
        return {}, {}
    return (dict(summary.schemas), dict(summary.channels)) if summary is not None else ({}, {})


def read_metadata(path: Path) -> dict[str, str]:
    """slamkit's metadata record: written before the first message, so found even in a cut file."""
    from mcap.records import Message, Metadata
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as fh:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Metadata) and record.name == "slamkit":
                    return dict(record.metadata)
                if isinstance(record, Message):
                    break
    except Exception:  # damaged: the metadata is missing, which the caller copes with
        pass
    return {}


def read_channels(path: Path) -> dict[str, str]:
    """Topic -> schema name of every channel, as the records themselves declare them (the first
    ``CHANNEL_SCAN_RECORDS`` records, so a file cut short before its summary, or with a damaged summary, still
    says what it holds); the summary's only where the records declare none."""
    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[str, int] = {}
    try:
        with open(path, "rb") as fh:
            for n, record in enumerate(StreamReader(fh, skip_magic=False).records):
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.topic] = record.schema_id
                if n >= CHANNEL_SCAN_RECORDS:
                    break
    except Exception:  # the file ends in a damaged record: what came before it counts
        pass
    if channels:
        return {topic: schemas.get(sid, "") for topic, sid in channels.items()}
    schemas_, channels_ = _summary_records(path)
    return {ch.topic: schemas_[ch.schema_id].name if ch.schema_id in schemas_ else "" for ch in channels_.values()}


def choose_topics(path: Path, channels: dict[str, str], color_topic: str | None, depth_topic: str | None,
                  calibration_topic: str | None) -> dict[str, str | None]:
    """The colour, depth and calibration topics: as configured, else slamkit's, else the first image topics whose
    names say colour/rgb and depth (and a camera-info topic)."""
    def pick(explicit: str | None, default: str, want: tuple[str, ...], hint: str) -> str | None:
        if explicit:
            if channels and explicit not in channels:
                raise SourceError(f"{path}: no topic {explicit!r} (topics: {', '.join(sorted(channels))})")
            return explicit
        if not channels or default in channels:
            return default
        for topic, schema in sorted(channels.items()):
            if schema.endswith(want) and hint in topic:
                return topic
        for topic, schema in sorted(channels.items()):
            if schema.endswith(want):
                return topic
        return None

    color = pick(color_topic, COLOR_TOPIC, IMAGES, "color") or pick(None, COLOR_TOPIC, IMAGES, "rgb")
    depth = pick(depth_topic, DEPTH_TOPIC, IMAGES, "depth")
    calib = pick(calibration_topic, CALIBRATION_TOPIC, CALIBRATIONS, "color")
    if color is None or depth is None or color == depth:
        raise SourceError(f"{path}: cannot tell the colour and depth topics apart (topics: "
                          f"{', '.join(sorted(channels)) or 'none found'}); set source.color_topic and source.depth_topic")
    return {"color": color, "depth": depth, "calibration": calib}


def _raw(msg: Any, itemsize: int) -> tuple[int, int, int]:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0 or step < w * itemsize or len(bytes(msg.data)) < h * step:
        raise ValueError(f"image {w}x{h} with step {step} does not fit its {len(bytes(msg.data))} bytes")
    return h, w, step


def decode_color(msg: Any, size: tuple[int, int] | None = None) -> NDArray[np.uint8]:
    """BGR colour of a CompressedImage (JPEG, PNG) or a raw Image (rgb8, bgr8, mono8); ``size`` (width, height), when
    known, is checked before a compressed image is decoded. ValueError for what cannot be decoded."""
    if getattr(msg, "format", None) is not None:  # CompressedImage (foxglove or ROS)
        return np.asarray(decode_image(bytes(msg.data), cv2.IMREAD_COLOR, size), np.uint8)
    enc = msg.encoding.lower()
    if enc in ("rgb8", "bgr8"):
        h, w, step = _raw(msg, 3)
        img = np.frombuffer(bytes(msg.data), np.uint8)[: h * step].reshape(h, step)[:, : w * 3].reshape(h, w, 3)
        return np.ascontiguousarray(img[..., ::-1]) if enc == "rgb8" else img.copy()
    if enc in ("mono8", "8uc1"):
        h, w, step = _raw(msg, 1)
        grey = np.frombuffer(bytes(msg.data), np.uint8)[: h * step].reshape(h, step)[:, :w]
        return np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), np.uint8)
    raise ValueError(f"colour encoding {msg.encoding!r} is not supported (rgb8, bgr8, mono8, jpeg, png)")


def decode_depth_m(msg: Any, units_per_m: float = 1000.0, size: tuple[int, int] | None = None) -> NDArray[np.float32]:
    """Depth in metres from 16UC1/mono16 or 16-bit PNG (``units_per_m``; REP 118: millimetres) or 32FC1 (metres)."""
    if getattr(msg, "format", None) is not None:
        raw = decode_image(bytes(msg.data), cv2.IMREAD_UNCHANGED, size)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(f"depth CompressedImage ({msg.format}) is not a 16-bit single-channel PNG")
        depth: NDArray[np.float32] = raw.astype(np.float32) * np.float32(1.0 / units_per_m)  # as the TUM source does
        return depth
    enc = msg.encoding.lower()
    big = bool(getattr(msg, "is_bigendian", False))
    if enc in ("16uc1", "mono16"):
        h, w, step = _raw(msg, 2)
        arr = np.frombuffer(bytes(msg.data)[: h * step], ">u2" if big else "<u2").reshape(h, step // 2)[:, :w]
        return np.asarray(arr.astype(np.float32) * np.float32(1.0 / units_per_m), np.float32)
    if enc == "32fc1":
        h, w, step = _raw(msg, 4)
        out = np.frombuffer(bytes(msg.data)[: h * step], ">f4" if big else "<f4").reshape(h, step // 4)[:, :w]
        out = out.astype(np.float32)
        out[~np.isfinite(out)] = 0
        return out
    raise ValueError(f"depth encoding {msg.encoding!r} is not supported (16UC1, mono16, 32FC1, 16-bit PNG)")
