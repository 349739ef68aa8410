"""The outside world: files, logs, simulator, CLI."""
