"""One module per CLI subcommand; ``slam.cli`` registers them. Each exposes ``command``."""
