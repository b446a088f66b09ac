"""The command line: ``cosim run | import-osm | sweep | report`` (the top layer; it only parses and
dispatches to the layers below)."""

from cosim.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
