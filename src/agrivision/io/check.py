"""Validate a bag before a pipeline runs on it: decode every message, check image sizes.

Used by ``agrivision info BAG --check``. It reads through :class:`~agrivision.io.bags.BagReader`,
the reader under every frame source, so it checks what the pipelines will see.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

from agrivision.errors import BagError, CalibrationError
from agrivision.io.bags import COMPRESSED_IMAGE, IMAGE, BagReader, CameraInfoMsg, ImageMsg


@dataclass(frozen=True)
class BagCheck:
    """Result of :func:`check_bag`.

    Attributes:
        messages: messages decoded, per topic.
        frames_checked: images compared with their CameraInfo, per image topic.
    """

    messages: dict[str, int]
    frames_checked: dict[str, int]


def check_bag(path: str | os.PathLike[str], topics: Sequence[str] | None = None,
              camera_info_topic: str | None = None) -> BagCheck:
    """Decode every message of ``topics`` (all supported topics when None).

    With ``camera_info_topic``, every Image / CompressedImage topic among them is also read
    compared with the latest CameraInfo before it (the first one for earlier images).

    Raises:
        TopicNotFoundError: a topic is not in the bag.
        DataFormatError, CalibrationError, BagError: the first invalid message (NaN latitude,
            zero focal length, corrupt data, image / camera_info size mismatch).
    """
    counts: dict[str, int] = {}
    check_mcap_crcs(path)
    with BagReader(path) as bag:
        selected = list(topics) if topics else None
        for record in bag.messages(selected):
            counts[record.topic] = counts.get(record.topic, 0) + 1
        image_topics = [t for t in (selected or bag.topic_names)
                        if bag.msgtype(t) in (IMAGE, COMPRESSED_IMAGE)]
        if camera_info_topic is not None:
            bag.read_camera_info(camera_info_topic)  # wrong type / missing topic fails here
    frames: dict[str, int] = {}
    if camera_info_topic is not None:
        if not image_topics:
            raise BagError(f"{path}: --camera-info given but no image topic selected")
        with BagReader(path) as bag:
            info = bag.read_camera_info(camera_info_topic)
            for rec in bag.messages([*image_topics, camera_info_topic]):
                if isinstance(rec, CameraInfoMsg):
                    info = rec
                    continue
                assert isinstance(rec, ImageMsg)
                cam = info.camera
                if rec.width != cam.width or rec.height != cam.height:
                    raise CalibrationError(
                        f"{bag.path}: image topic '{rec.topic}' at {rec.timestamp_ns} ns is "
                        f"{rec.width}x{rec.height} px but camera_info topic '{camera_info_topic}' says "
                        f"{cam.width}x{cam.height} px")
                frames[rec.topic] = frames.get(rec.topic, 0) + 1
    return BagCheck(messages=counts, frames_checked=frames)


def check_mcap_crcs(path: str | os.PathLike[str]) -> None:
    """MCAP chunks carry a CRC-32 of their data (agrivision writes it): a mismatch names the
    chunk, its topics and the indices of the messages it holds."""
    from pathlib import Path

    from agrivision.io.mcap_crc import verify_chunk_crcs

    p = Path(path)
    if not (p.suffix == ".mcap" or (p.is_dir() and any(p.glob("*.mcap")))):
        return
    bad = verify_chunk_crcs(p)
    if bad:
        chunk = bad[0]
        spans = ", ".join(f"'{t}' messages {a}-{b}" for t, (a, b) in chunk.topics.items())
        raise BagError(f"{chunk.file}: chunk {chunk.index} fails its CRC check (corrupt data) in messages "
                       f"{chunk.first_message}-{chunk.last_message}: {spans}"
                       + (f"; {len(bad) - 1} more corrupt chunks" if len(bad) > 1 else ""))
