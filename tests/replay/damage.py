"""Rewrite a strain log with damage applied (the probes of docs/robustness.md): a stuck gauge, all-zero strain, a
wrong shaft speed, a unit mix-up. Reads through the public reader and writes through the public writer, so that
the damaged log is a valid log whose *content* is wrong."""

from __future__ import annotations

import dataclasses

import numpy as np

from flexbearing.replay import LogMetadata, StrainLogWriter, open_log

TRUTH = ("/truth/loads", "/truth/displacement", "/truth/cage", "/truth/element_loads")


def rewrite(src, dst, *, strain=None, speed=None, units: str | None = None, t_end: float | None = None):
    """Copy ``src`` to ``dst`` with ``strain(t, x) -> x`` [m/m] and ``speed(t, w) -> w`` [rad/s] applied per
    message; ``units`` stores the strain in another unit *without* converting it (the mix-up)."""
    with open_log(src) as lg:
        meta: LogMetadata = lg.metadata
        topics = {t.name for t in lg.topics}
        out_meta = meta if units is None else dataclasses.replace(meta, strain_units=units)
        factor = 1.0
        if units is not None:  # write the numbers as they are, labelled with the other unit
            from flexbearing.replay import STRAIN_UNITS
            factor = STRAIN_UNITS[units]
        with StrainLogWriter(dst, out_meta, time_origin_ns=lg.time_origin_ns) as w:
            for b in lg.iter_topic("/strain", t_end=t_end):
                x = b.data["strain"]
                if strain is not None:
                    x = strain(b.t, x.copy())
                w.write_strain(b.t[0], x * factor, sample_times_s=b.t)
            for b in lg.iter_topic("/shaft", t_end=t_end):
                sp = b.data["speed_rad_s"]
                if speed is not None:
                    sp = speed(b.t, sp.copy())
                w.write_shaft(b.t[0], b.data["angle_rad"], sp, sample_times_s=b.t)
            for topic in TRUTH:
                if topic not in topics:
                    continue
                for b in lg.iter_topic(topic, t_end=t_end):
                    d = b.data
                    if topic == "/truth/loads":
                        w.write_loads(b.t[0], np.column_stack([d[k] for k in ("fx", "fy", "fz", "mx", "my")]),
                                      sample_times_s=b.t)
                    elif topic == "/truth/displacement":
                        w.write_displacement(b.t[0], np.column_stack([d[k] for k in ("dx", "dy", "dz", "gx", "gy")]),
                                             sample_times_s=b.t)
                    elif topic == "/truth/cage":
                        w.write_cage(b.t[0], d["angle_rad"], d["rate_rad_s"], sample_times_s=b.t)
                    else:
                        w.write_element_loads(b.t[0], d["load"], sample_times_s=b.t)
    return dst
