"""Decoding a whole bus log through protocol/robot.dbc at once: the frames of each id as one
array, each signal taken out of it by shift and mask (cantools' definitions: start bit,
length, sign, scale, offset), so that a 30 s log (75 000 frames) decodes in milliseconds
instead of cantools' second. Every signal of robot.dbc is a little-endian integer; a
message with any other kind of signal is decoded frame by frame by cantools itself.
Tests hold the values equal to cantools' decode_message."""
from __future__ import annotations

import numpy as np

from specfmt.dbc import database


def _vectorizable(msg) -> bool:
    return msg.length <= 8 and all(s.byte_order == "little_endian" and not s.is_float
                                   and not s.is_multiplexer and s.multiplexer_ids is None
                                   for s in msg.signals)


def decode_columns(ids, datas):
    """[(frame name, indices of its frames, {signal: values})] in name order, for the frames
    whose id is in robot.dbc and whose length is the DBC's; values are int64 where the
    signal is a raw integer (scale 1, offset 0), else float64 (raw * scale + offset)."""
    db = database()
    ids = np.asarray(ids, dtype=np.int64)
    out = []
    for can_id in np.unique(ids).tolist():
        try:
            msg = db.get_message_by_frame_id(int(can_id))
        except KeyError:
            continue
        rows = [k for k in np.flatnonzero(ids == can_id).tolist() if len(datas[k]) == msg.length]
        if not rows:
            continue
        if _vectorizable(msg):
            buf = b"".join(bytes(datas[k]).ljust(8, b"\0") for k in rows)
            word = np.frombuffer(buf, dtype="<u8")
            values = {}
            for s in msg.signals:
                raw = ((word >> np.uint64(s.start)) & np.uint64((1 << s.length) - 1)).astype(np.int64)
                if s.is_signed:
                    raw = np.where(raw >= 1 << (s.length - 1), raw - (1 << s.length), raw)
                if s.scale == 1 and s.offset == 0:
                    values[s.name] = raw
                else:
                    values[s.name] = raw * float(s.scale) + float(s.offset)
        else:
            dec = [msg.decode(bytes(datas[k]), decode_choices=False, scaling=True) for k in rows]
            values = {s.name: np.array([d[s.name] for d in dec]) for s in msg.signals}
        out.append((msg.name, rows, values))
    return sorted(out, key=lambda item: item[0])
