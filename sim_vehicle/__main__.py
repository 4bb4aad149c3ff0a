"""``python -m sim_vehicle``: run N simulated PX4-style vehicles until Ctrl-C (or --duration-s)."""

from __future__ import annotations

import asyncio
import logging
import signal
import sys

from .cli import build_parser, config_from_args
from .errors import ConfigError
from .server import SimServer


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg, field = config_from_args(args)
    except ConfigError as exc:
        sys.stderr.write(f"sim_vehicle: error: {exc}\n")
        return 2
    return asyncio.run(_run(cfg, field))


async def _run(cfg, field) -> int:
    server = SimServer(cfg, field)
    try:
        await server.start()
    except ConfigError as exc:
        sys.stderr.write(f"sim_vehicle: error: {exc}\n")
        return 2
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, server.stop)
        except (NotImplementedError, RuntimeError):
            pass
    try:
        await server.wait()
    finally:
        await server.close()
    st = server.status()
    logger = logging.getLogger("sim_vehicle")
    logger.info("stopped at sim %.2f s after %.3f s wall (%.2fx), cpu %.3f s",
                st["sim_time_s"], st["wall_s"], st["ratio"], st["cpu_s"])
    ls = st["lockstep"]
    if ls["on"]:
        logger.info("lockstep: held %.2fx sim/wall since the clock started; %d periods, %d waits, %d re-sends, "
                    "%d detaches, %d re-attaches; attached at the end %s", ls["sim_wall_ratio"], ls["periods"],
                    ls["waits"], ls["resends"], ls["detaches"], ls["reattaches"], ls["attached"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
