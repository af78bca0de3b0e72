"""MCAP chunks with their CRC: rosbags' MCAP writer, which writes chunk CRC 0 ("none").

A chunk's CRC32 (of its uncompressed records) is what lets a reader tell a damaged chunk
from data: without it a flipped byte inside a message reads as a changed value.
:class:`CrcMcapWriter` computes it with ``zlib.crc32`` when a chunk closes and writes it into
the chunk record just written; :class:`CrcWriter` is rosbags' bag ``Writer`` using it.
``star_ros.bags.mcap`` checks the CRC on read (a mismatch costs that chunk, reported).

Why not the official ``mcap`` library: measured in ``bench/bench_mcap_crc.py`` (see
``docs/reliability.md``); it would replace the writer under the durable layer of
``bags.BagWriter`` and ``bag_repair``, for the same bytes on disk.
"""
from __future__ import annotations

import struct
import zlib

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter

__all__ = ['CrcMcapWriter', 'CrcWriter']

_CRC_AT = 9 + 8 + 8 + 8      # record opcode and length, then start, end, uncompressed size


class CrcMcapWriter(McapWriter):
    """rosbags' ``McapWriter`` that fills in each chunk's CRC32."""

    def close_chunk(self) -> None:
        crc = zlib.crc32(self.chunk.bio.getbuffer())
        super().close_chunk()
        (chunk_start,) = struct.unpack_from('<Q', self.chunks[-1].getbuffer(), 16)
        end = self.bio.tell()
        self.bio.seek(chunk_start + _CRC_AT)
        self.bio.write(struct.pack('<I', crc))
        self.bio.seek(end)


class CrcWriter(Writer):
    """rosbags' rosbag2 ``Writer`` whose MCAP storage writes chunk CRCs."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: CrcMcapWriter}
