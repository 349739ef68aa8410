"""``--bearing FILE``, the same option on every command: the instrumented bearing (docs/bearing-config.md)."""

from __future__ import annotations

BEARING_HELP = ("bearing TOML (docs/bearing-config.md: [materials], [[rows]], optional [outer_ring] and "
                "[gauges]); default: the built-in HBU3. Its FE studies and models are derived on first use "
                "and cached")


def add_bearing_argument(p) -> None:
    """Register ``--bearing FILE`` on the sub-parser ``p``."""
    p.add_argument("--bearing", metavar="FILE.toml", default=None, help=BEARING_HELP)


def instrumented(args):
    """The instrumented bearing of ``args.bearing`` (None: the built-in HBU3)."""
    from ..formats._config import load_instrumented_bearing

    return load_instrumented_bearing(getattr(args, "bearing", None))


def with_bearing(cfg, args):
    """``cfg`` (a ReplayConfig) estimating the bearing of ``--bearing`` (unchanged without the option)."""
    import dataclasses

    if getattr(args, "bearing", None) is None:
        return cfg
    return dataclasses.replace(cfg, bearing=instrumented(args))
