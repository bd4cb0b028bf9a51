"""The command line: one entry point, ``teleop-net``, with subcommands (:mod:`.commands`),
the real-time ones (:mod:`.runtime`) and the container ones (:mod:`.conduct`)."""

from .commands import main

__all__ = ["main"]
